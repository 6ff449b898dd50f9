"""MegaDepth pairs of an index as training items (features extracted on the fly or read from a cache)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..depth import DepthError, depth_ground_truth, pixel_K, read_depth, relative_pose, scale_K
from ...features.base import pair_shape_arrays
from .index import read_index


# ---------------------------------------------------------------- the dataset
def load_view(root: Path, image_path: str, K: np.ndarray, long_side: int | None):
    """(gray image resized so that its long side is `long_side`, pixel intrinsics of it, (sx, sy))."""
    from ...io.images import read_image, resize_long_side

    img = read_image(Path(root) / image_path, grayscale=True)
    h, w = img.shape
    small, _ = resize_long_side(img, long_side)
    sx, sy = small.shape[1] / w, small.shape[0] / h
    return small, pixel_K(scale_K(K, sx, sy)), (sx, sy)


class MegaDepthDataset:
    """Pairs of a MegaDepth index as training items, in sam.data.pairs.PairDataset's format:
    keypoints0/1 [K, 2] (pixels of the resized images), scores0/1 [K], descriptors0/1 [K, D], gt_matches0/1 [K]
    (-1 unmatched, -2 ignored), image_size [2] (W, H of image 0) plus image_size0/1, K0/K1 [3, 3] pixel
    intrinsics of the resized images, T_0to1 [4, 4], overlap. Every image is padded to `num_keypoints` with
    random keypoints (score 0), so items stack.

    Features come from an hloc features.h5 `cache` (keypoints in original pixels, extracted at `long_side`)
    when it has the image, else they are extracted on the fly. A pair whose image or depth cannot be read is
    reported (`self.failures`, a warning) and replaced by the next pair.
    """

    def __init__(self, index, root=None, long_side: int | None = 960, num_keypoints: int = 1024,
                 features: str = "rootsift", cache=None, max_pairs: int | None = None,
                 superpoint_weights: str | None = None, positive_px: float = 3.0, negative_px: float = 5.0,
                 depth_tolerance: float = 0.2, seed: int = 0):
        from ...features import build_extractor

        self.index_path = str(index)
        data = read_index(index)
        self.root = Path(root or data["root"])
        if not self.root.is_dir():
            raise FileNotFoundError(f"MegaDepth root not found: {self.root} (pass data.megadepth.root)")
        self.data = data
        self.pairs = data["pairs"][:max_pairs] if max_pairs else data["pairs"]
        if len(self.pairs) == 0:
            raise ValueError(f"{index} holds no pairs")
        self.long_side, self.num_keypoints = long_side, int(num_keypoints)
        self.gt = dict(positive_px=positive_px, negative_px=negative_px, depth_tolerance=depth_tolerance)
        self.seed = seed
        self.extractor = build_extractor(features, num_keypoints, superpoint_weights)
        self.cache = str(cache) if cache else None
        self._cache_file = None
        if self.cache:
            from ...io.hloc import root_attrs

            attrs = root_attrs(self.cache)
            if attrs and (attrs.get("features") not in (None, features) or
                          int(attrs.get("long_side", long_side or 0)) != int(long_side or 0)):
                raise ValueError(f"feature cache {self.cache} holds {attrs.get('features')} at long side "
                                 f"{attrs.get('long_side')}, not {features} at {long_side}")
        self.attrs = {"features": features, "descriptor_dim": self.extractor.descriptor_dim,
                      "num_keypoints": self.num_keypoints, "format": "megadepth"}
        self.failures: list[tuple[int, str]] = []

    def __len__(self):
        return len(self.pairs)

    def _features(self, name: str, image: np.ndarray, scale):
        from ...features import Features
        from ...io.hloc import feature_group_status, open_h5, read_feature_arrays

        if self.cache and Path(self.cache).is_file():
            if self._cache_file is None:
                self._cache_file = open_h5(self.cache)
            if feature_group_status(self._cache_file, name)[0]:
                f = Features(**read_feature_arrays(self._cache_file, name))
                return f.scaled(float(scale[0]), float(scale[1]), (image.shape[1], image.shape[0]))
        return self.extractor.extract(image)

    def load_pair(self, i: int) -> dict:
        """Item i, raising ImageError / DepthError when a file is bad."""
        import torch

        d = self.data
        a, b = (int(x) for x in self.pairs[i])
        rng = np.random.default_rng([self.seed, i])
        views = []
        for k in (a, b):
            img, K, scale = load_view(self.root, str(d["image_paths"][k]), d["intrinsics"][k], self.long_side)
            depth = read_depth(self.root / str(d["depth_paths"][k]))
            f = self._features(str(d["image_paths"][k]), img, scale)
            f = self.extractor.pad(img, f, self.num_keypoints, rng)
            if len(f) > self.num_keypoints:  # a cache written with more keypoints: keep the strongest
                keep = np.argsort(-f.scores, kind="stable")[: self.num_keypoints]
                f = f.select(keep)
            views.append((img, K, depth, f))
        (img0, K0, depth0, f0), (img1, K1, depth1, f1) = views
        T = relative_pose(d["poses"][a], d["poses"][b])
        size0, size1 = (img0.shape[1], img0.shape[0]), (img1.shape[1], img1.shape[0])
        gt0, gt1 = depth_ground_truth(f0.keypoints, f1.keypoints, depth0, depth1, K0, K1, T, size0, size1,
                                      depth0.shape[1] / size0[0], depth1.shape[1] / size1[0], **self.gt)
        t = lambda x, dt=torch.float32: torch.as_tensor(np.asarray(x), dtype=dt)  # noqa: E731
        return {"keypoints0": t(f0.keypoints), "keypoints1": t(f1.keypoints), "scores0": t(f0.scores),
                "scores1": t(f1.scores), "descriptors0": t(f0.descriptors), "descriptors1": t(f1.descriptors),
                "gt_matches0": t(gt0, torch.long), "gt_matches1": t(gt1, torch.long),
                "image_size": t(size0), "image_size0": t(size0), "image_size1": t(size1),
                "K0": t(K0), "K1": t(K1), "T_0to1": t(T), "overlap": t(float(d["overlap"][i])),
                **{k: t(v) for k, v in pair_shape_arrays(f0, f1).items()}}

    def __getitem__(self, i: int) -> dict:
        import warnings

        from ...io.images import ImageError

        for attempt in range(min(len(self), 20)):
            j = (i + attempt) % len(self)
            try:
                return self.load_pair(j)
            except (ImageError, DepthError) as e:
                self.failures.append((j, str(e)))
                warnings.warn(f"MegaDepth pair {j} skipped: {e}", RuntimeWarning, stacklevel=2)
        raise RuntimeError(f"{self.index_path}: 20 pairs in a row from {i} have unreadable images or depth "
                           f"(last: {self.failures[-1][1]})")


def cache_features(index, out, root=None, long_side: int | None = 960, num_keypoints: int = 1024,
                   features: str = "rootsift", superpoint_weights: str | None = None, progress=None,
                   as_matched: bool = False) -> dict:
    """Extract the features of every image of the index once, into an hloc features.h5 (atomically;
    keypoints in original pixels; root attrs features, long_side, num_keypoints, extraction). `as_matched`: each
    view (at `long_side`) extracted as `samcli match` extracts an image (`sam.features.AsMatched`)."""
    import h5py

    from ...features import build_extractor
    from ...io.atomic import atomic_output
    from ...io.hloc import features_to_datasets
    from ...io.images import ImageError

    data = read_index(index)
    root = Path(root or data["root"])
    extractor = build_extractor(features, num_keypoints, superpoint_weights, as_matched=as_matched)
    failed = []
    with atomic_output(out) as tmp, h5py.File(tmp, "w") as f:
        f.attrs.update(features=features, long_side=int(long_side or 0), num_keypoints=int(num_keypoints),
                       extraction="as-matched" if as_matched else "own-size")
        first = {}
        for k, name in enumerate(map(str, data["image_paths"])):
            first.setdefault(name, k)
        for name, k in sorted(first.items()):
            try:
                img, _, (sx, sy) = load_view(root, name, data["intrinsics"][k], long_side)
            except ImageError as e:
                failed.append((name, str(e)))
                continue
            size = (round(img.shape[1] / sx), round(img.shape[0] / sy))
            feats = extractor.extract(img).scaled(1 / sx, 1 / sy, size)  # original pixels; SIFT's sizes with them
            g = f.create_group(name)
            for key, value in features_to_datasets(feats).items():
                g.create_dataset(key, data=value)
            if progress:
                progress()
    return {"images": len(first), "failed": failed}
