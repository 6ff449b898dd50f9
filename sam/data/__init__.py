"""Training data: homography pairs (h5 of `samcli prepare homography`) and MegaDepth indices."""
from __future__ import annotations

DATA_FORMATS = ("pairs", "megadepth")
GROUND_TRUTH_TIES = ("index", "descriptor")  # data.ground_truth_ties


def build_dataset(path, cfg: dict, max_pairs: int | None = None, recombine: bool = False,
                  ground_truth_px: tuple[float, float] | None = None, ties_by_descriptor: bool = False):
    """The dataset at `path` in the format named by cfg["data"]["format"] (default "pairs"); a list of paths is
    their sam.data.mix.DatasetMix (e.g. homography pairs + depth pairs of `prepare depth-pairs`), `max_pairs`
    applying to each.

    pairs: sam.data.pairs.PairDataset (h5 pair file; `ground_truth_px` (positive, negative) relabels its
    homography pairs at those radii, `ties_by_descriptor` pairs co-located keypoints by descriptor), or with
    `recombine` (the training set when cfg["data"]["recombine"]["enabled"]) sam.data.views.ViewPairDataset: every two
    views of a photo.
    megadepth: sam.data.megadepth.MegaDepthDataset over an index, with the options of cfg["data"]["megadepth"] (root, long_side, num_keypoints, features, cache,
    superpoint_weights). Both expose `.attrs` with "features" and "descriptor_dim" and return items that
    `sam.data.pairs.collate` stacks.
    """
    if isinstance(path, (list, tuple)):
        from .mix import DatasetMix

        return DatasetMix([build_dataset(p, cfg, max_pairs, recombine, ground_truth_px, ties_by_descriptor) for p in path],
                          [str(p) for p in path])
    data_cfg = cfg.get("data", {})
    fmt = data_cfg.get("format") or "pairs"
    if recombine and fmt != "pairs":
        raise ValueError("data.recombine needs data.format pairs (homography pair files)")
    if (ground_truth_px is not None or ties_by_descriptor) and (recombine or fmt != "pairs"):
        raise ValueError("data.ground_truth_px and data.ground_truth_ties relabel stored pair files: they need "
                         "data.format pairs without recombine")
    if recombine:
        from .views import ViewPairDataset

        rc = data_cfg.get("recombine") or {}
        return ViewPairDataset(path, max_pairs, rc.get("min_overlap", 0.25), rc.get("max_scale_change", 2.2))
    if fmt == "pairs":
        from .pairs import PairDataset

        return PairDataset(path, max_pairs, ground_truth_px, ties_by_descriptor)
    if fmt == "megadepth":
        from .megadepth import MegaDepthDataset

        md = dict(data_cfg.get("megadepth") or {})
        return MegaDepthDataset(path, root=md.get("root"), long_side=md.get("long_side", 960),
                                num_keypoints=md.get("num_keypoints", 1024), features=md.get("features", "rootsift"),
                                cache=md.get("cache"), max_pairs=max_pairs, superpoint_weights=md.get("superpoint_weights"),
                                seed=int(cfg.get("train", {}).get("seed", 0)))
    raise ValueError(f"unknown data.format '{fmt}': choose one of {', '.join(DATA_FORMATS)}")
