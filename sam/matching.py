"""Matching two images end to end: features -> SAM -> matches -> RANSAC. The CLI, the batch matcher
and the app all call this module, so there is one implementation of the main job."""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .defaults import DEFAULT_MAX_KEYPOINTS
from .features import Features, build_extractor, extract_at_long_side, to_gray
from .features.base import pair_input, require_descriptor_dim
from .io.images import decode_image, long_side_size
from .io.weights import weights_path
from .model import load_sam
from .robust import find_fundamental, find_homography
from .model.matcher import filter_matches

MAX_IMAGE_SIDE = 2000  # the most a long side is extracted at unless --resize asks for more (resize 0 = original size up to it)


@dataclass
class MatchResult:
    """Matches of one pair, in original-image pixels."""

    keypoints0: np.ndarray          # [M, 2]
    keypoints1: np.ndarray          # [N, 2]
    matches0: np.ndarray            # [M] index into keypoints1 or -1
    matching_scores0: np.ndarray    # [M]
    groups0: np.ndarray             # [M] 0 = overlap group, 1 = non-overlap
    groups1: np.ndarray             # [N]
    image_size0: tuple[int, int]    # (W, H) of the original images
    image_size1: tuple[int, int]
    inliers: np.ndarray | None = None   # [n_matches] bool, for the rows of `pairs`
    geometry: np.ndarray | None = None  # 3x3 homography or fundamental matrix
    ransac: str = "none"
    timings: dict = field(default_factory=dict)  # seconds per stage
    notices: list = field(default_factory=list)

    @property
    def pairs(self) -> np.ndarray:
        """[K, 2] (index0, index1) of the matches."""
        idx0 = np.nonzero(self.matches0 >= 0)[0]
        return np.stack([idx0, self.matches0[idx0]], 1).astype(np.int64) if len(idx0) else np.zeros((0, 2), np.int64)

    def summary(self) -> dict:
        n = len(self.pairs)
        return {
            "keypoints0": int(len(self.keypoints0)), "keypoints1": int(len(self.keypoints1)), "matches": int(n),
            "inliers": int(self.inliers.sum()) if self.inliers is not None else None, "ransac": self.ransac,
            "timings_ms": {k: round(1000 * v, 1) for k, v in self.timings.items()}, "notices": list(self.notices),
        }

    def arrays(self) -> dict:
        pairs = self.pairs
        out = {"keypoints0": self.keypoints0, "keypoints1": self.keypoints1, "matches0": self.matches0,
               "matching_scores0": self.matching_scores0, "groups0": self.groups0, "groups1": self.groups1,
               "matches": pairs, "scores": self.matching_scores0[pairs[:, 0]] if len(pairs) else np.zeros(0, np.float32),
               "image_size0": np.array(self.image_size0), "image_size1": np.array(self.image_size1)}
        if self.inliers is not None:
            out["inliers"] = self.inliers
        if self.geometry is not None:
            out["geometry"] = self.geometry
        return out

    def save(self, path) -> Path:
        """Write .npz, .json or .h5 (by extension), atomically."""
        from .io.atomic import atomic_output

        path = Path(path)
        ext = path.suffix.lower()
        if ext not in (".npz", ".json", ".h5"):
            raise ValueError(f"cannot save matches as '{ext}': use .npz, .json or .h5")
        arrays = self.arrays()
        with atomic_output(path) as tmp:
            if ext == ".npz":
                with open(tmp, "wb") as f:
                    np.savez(f, **arrays)
            elif ext == ".json":
                doc = {k: v.tolist() for k, v in arrays.items()}
                doc["summary"] = self.summary()
                tmp.write_text(json.dumps(doc))
            else:
                import h5py

                with h5py.File(tmp, "w") as f:
                    for k, v in arrays.items():
                        f.create_dataset(k, data=v)
        return path


def estimate_geometry(p0: np.ndarray, p1: np.ndarray, method: str, threshold: float):
    """(matrix, inlier mask) by sam.robust's MAGSAC++ preset; (None, None) for 'none'."""
    if method == "none":
        return None, None
    if method not in ("homography", "fundamental"):
        raise ValueError(f"unknown RANSAC model '{method}': homography, fundamental or none")
    fit = find_homography if method == "homography" else find_fundamental
    return fit(p0, p1, threshold, "magsac++")


class Matcher:
    """Extractor + matcher, loaded once. `match(img0, img1)` -> MatchResult.

    matcher: "sam" (the weights given, default the shipped ones) or any other name of
    `sam.eval.baselines.MATCHER_NAMES` (pretrained LightGlue / LighterGlue, nearest-neighbour rules), on
    `features` (default: what the weights or the peer were trained on). Only SAM assigns groups."""

    def __init__(self, weights=None, max_keypoints: int = DEFAULT_MAX_KEYPOINTS, threshold: float | None = None, features: str | None = None,
                 device: str = "cpu", superpoint_weights: str | None = None, sinkhorn_iterations: int | None = None,
                 matcher: str = "sam", detection_threshold: float | None = None, dtype: str | None = None,
                 runtime: str = "torch"):
        from .eval.baselines import build_matcher
        from .onnx.runtime import check_runtime

        self.device = device
        self.matcher_name = matcher
        self.model = self.peer = None
        self.weights_meta: dict = {}  # of SAM weights: "features", "step", "recipe", ...
        # runtime "onnx": SAM's graph on onnxruntime (sam.onnx.runtime.OnnxSAM, exported once into a cache), fp32
        self.runtime = check_runtime(runtime)
        if matcher == "sam":
            self.weights = weights_path(weights)
            if runtime == "onnx":
                from .onnx.runtime import load_onnx_sam

                self.model, self.weights_meta = load_onnx_sam(self.weights, threshold, sinkhorn_iterations, dtype, device)
            else:
                self.model, self.weights_meta = load_sam(self.weights, device, match_threshold=threshold,
                                                         sinkhorn_iterations=sinkhorn_iterations, inference_dtype=dtype)
            trained_on = self.weights_meta["features"]
            input_dim = self.model.conf["input_dim"]
        else:
            if weights is not None:
                raise ValueError(f"--weights is for --matcher sam, not '{matcher}'")
            if runtime != "torch":
                raise ValueError(f"--runtime {runtime} runs SAM only, not matcher '{matcher}'")
            self.weights = None
            self.peer = build_matcher(matcher, None, device, threshold)
            trained_on, input_dim = self.peer.features, self.peer.input_dim
        self.features = features or trained_on or "rootsift"
        if matcher == "sam" and self.features != trained_on:
            raise ValueError(f"the weights {self.weights.name} were trained on {trained_on} features, not {self.features}")
        self.extractor = build_extractor(self.features, max_keypoints, superpoint_weights, detection_threshold)
        require_descriptor_dim(self.extractor.descriptor_dim, input_dim, self.features,
                               f"the model of {self.weights.name}" if matcher == "sam" else f"matcher '{matcher}'")

    def long_side(self, resize: int | None = None) -> int:
        """The long side (px) images larger than it are downscaled to: `resize`, or with None the extractor's
        matching size (1024 for learned features, 1600 for SIFT), with 0 the original size up to MAX_IMAGE_SIDE.
        An extractor with `upsample` set (ALIKED by default, as LightGlue's `extract`) also brings smaller images
        up to it, except with resize 0 (see `extract`)."""
        if resize is None:
            return self.extractor.matching_long_side
        if 0 < resize < 16:
            raise ValueError(f"resize {resize}: give a long side of at least 16 px, or 0 for the original size")
        return int(resize) or MAX_IMAGE_SIDE

    def extract(self, image: np.ndarray, resize: int | None = None, notices: list | None = None,
                original_size: tuple[int, int] | None = None) -> Features:
        """Features in the pixels of the original image, whatever resizing happens inside. `original_size`
        (W, H): the size of the picture that `image` is a reduced decoding of (sam.io.images.decode_image)."""
        gray = to_gray(image)
        h, w = gray.shape
        W, H = original_size or (w, h)
        if h < 2 or w < 2:
            raise ValueError(f"image of {W}x{H} pixels is too small to match")
        long_side = self.long_side(resize)
        if hasattr(self.extractor, "extract_for_matching"):
            # the extractor resizes itself, in float (ALIKED: the reference pipeline, LightGlue's `extract`): to
            # `long_side`, smaller images up too when its `upsample` is set, except with resize 0 (original size)
            upsample = bool(getattr(self.extractor, "upsample", False)) and resize != 0
            size = self.extractor.matching_size(w, h, long_side, upsample)
            if (size != (w, h) or (W, H) != (w, h)) and notices is not None and not resize:
                notices.append(f"image of {W}x{H} resized to {size[0]}x{size[1]} for matching")
        else:
            upsample, (size, scale) = None, long_side_size(w, h, long_side)
            if (scale != 1.0 or (W, H) != (w, h)) and notices is not None and not resize:
                notices.append(f"image of {W}x{H} resized to {size[0]}x{size[1]} for matching")
        feats = extract_at_long_side(self.extractor, gray, long_side, upsample)
        return feats if (W, H) == (w, h) else feats.scaled(W / w, H / h, (W, H))

    @torch.inference_mode()
    def match_features(self, f0: Features, f1: Features, match_threshold: float | None = None) -> dict:
        """Model output for one pair (batch of 1), numpy arrays. match_threshold: SAM's θ for this call
        (default: the model's), applied to the same assignment; the model itself is never changed."""
        data = pair_input(f0, f1, self.device)
        if self.model is None:  # a peer or an NN rule: no groups
            out = self.peer(data)
            return {"matches0": out["matches0"][0].cpu().numpy(), "matching_scores0": out["matching_scores0"][0].cpu().numpy(),
                    "groups0": np.zeros(len(f0), np.int64), "groups1": np.zeros(len(f1), np.int64)}
        if self.runtime == "onnx":  # θ is an input of the graph: the same assignment, filtered at this threshold
            out = self.model(data, None if match_threshold is None else float(match_threshold))
        else:
            out = self.model(data)
            if match_threshold is not None:
                out["matches0"], _, out["matching_scores0"], _ = filter_matches(out["log_assignment"], float(match_threshold))
        return {k: out[k][0].cpu().numpy() for k in ("matches0", "matching_scores0", "groups0", "groups1")}

    def match(self, image0, image1, resize: int | None = None, ransac: str = "homography",
              ransac_threshold: float | None = None, original_sizes=(None, None),
              match_threshold: float | None = None) -> MatchResult:
        """Match two images (paths or arrays). Keypoints and matches come back in original pixels;
        `original_sizes` ((W, H) or None per image) for arrays decoded at reduced size (decode_image)."""
        timings, notices = {}, []
        t = time.perf_counter()
        sizes = list(original_sizes)
        images = []
        for i, image in enumerate((image0, image1)):
            if isinstance(image, (str, Path)):
                image, sizes[i] = decode_image(image)
            images.append(image)
        img0, img1 = images
        timings["load"] = time.perf_counter() - t
        t = time.perf_counter()
        f0 = self.extract(img0, resize, notices, sizes[0])
        f1 = self.extract(img1, resize, notices, sizes[1])
        timings["features"] = time.perf_counter() - t
        for i, f in enumerate((f0, f1)):
            if len(f) == 0:
                notices.append(f"no keypoints found in image {i}: nothing to match")
        t = time.perf_counter()
        out = self.match_features(f0, f1, match_threshold)
        timings["matching"] = time.perf_counter() - t
        result = MatchResult(f0.keypoints, f1.keypoints, out["matches0"].astype(np.int64),
                             out["matching_scores0"].astype(np.float32), out["groups0"].astype(np.int64),
                             out["groups1"].astype(np.int64), f0.image_size, f1.image_size, timings=timings, notices=notices)
        t = time.perf_counter()
        pairs = result.pairs
        thr = ransac_threshold if ransac_threshold is not None else (3.0 if ransac == "homography" else 1.0)
        result.geometry, result.inliers = estimate_geometry(
            f0.keypoints[pairs[:, 0]].astype(np.float64), f1.keypoints[pairs[:, 1]].astype(np.float64), ransac, thr)
        result.ransac = ransac
        timings["ransac"] = time.perf_counter() - t
        return result
