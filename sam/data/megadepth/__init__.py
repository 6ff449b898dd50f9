"""MegaDepth (DESIGN.md "MegaDepth"), one module per step: `scenes` (scene info from D2-Net files or COLMAP
models, pair overlap and scale), `index` (pairs sampled by overlap into the index `samcli prepare megadepth`
writes) and `dataset` (the index's pairs as training items; features on the fly or from a cache) and `pair_file` (those
items written as a pair file, for teacher labels and training beside homography pairs)."""
from .dataset import MegaDepthDataset, cache_features, load_view
from .pair_file import DEPTH_KEYS, write_depth_pairs
from .index import INDEX_FORMAT, INDEX_VERSION, build_index, prepare_megadepth, read_index, sample_pairs, write_index
from .scenes import (IMAGE_DIRS, SceneInfo, find_scenes, load_scene_info, overlap_matrix, pair_scale_ratio,
                     save_scene_info, scene_info_from_colmap)

__all__ = ["DEPTH_KEYS", "INDEX_FORMAT", "INDEX_VERSION", "IMAGE_DIRS", "MegaDepthDataset", "SceneInfo", "build_index",
           "cache_features", "find_scenes", "load_scene_info", "load_view", "overlap_matrix", "pair_scale_ratio",
           "prepare_megadepth", "read_index", "sample_pairs", "save_scene_info", "scene_info_from_colmap", "write_depth_pairs",
           "write_index"]
