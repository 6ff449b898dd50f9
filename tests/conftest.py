import os
from pathlib import Path

import pytest
import torch

torch.set_num_threads(int(os.environ.get("SAM_TEST_THREADS", "2")))


def random_pair(B=1, M=32, N=None, dim=32, seed=0, outliers=0.25, noise=0.05):
    """image1 = a known permutation of image0 plus noise, with a fraction of outliers in both images.
    Returns (data, gt_matches0, gt_matches1)."""
    g = torch.Generator().manual_seed(seed)
    N = N or M
    n_in = int(round(min(M, N) * (1 - outliers)))
    kpts0 = torch.rand(B, M, 2, generator=g) * torch.tensor([640.0, 480.0])
    desc0 = torch.nn.functional.normalize(torch.randn(B, M, dim, generator=g), dim=-1)
    kpts1 = torch.rand(B, N, 2, generator=g) * torch.tensor([640.0, 480.0])
    desc1 = torch.nn.functional.normalize(torch.randn(B, N, dim, generator=g), dim=-1)
    gt0 = torch.full((B, M), -1, dtype=torch.long)
    gt1 = torch.full((B, N), -1, dtype=torch.long)
    for b in range(B):
        src = torch.randperm(M, generator=g)[:n_in]
        dst = torch.randperm(N, generator=g)[:n_in]
        kpts1[b, dst] = kpts0[b, src] + torch.randn(n_in, 2, generator=g)
        desc1[b, dst] = torch.nn.functional.normalize(desc0[b, src] + noise * torch.randn(n_in, dim, generator=g), dim=-1)
        gt0[b, src] = dst
        gt1[b, dst] = src
    size = torch.tensor([[640.0, 480.0]] * B)
    data = {"image0": {"keypoints": kpts0, "descriptors": desc0, "scores": torch.ones(B, M), "image_size": size},
            "image1": {"keypoints": kpts1, "descriptors": desc1, "scores": torch.ones(B, N), "image_size": size}}
    return data, gt0, gt1


def padded_batch(pairs: list[dict]) -> dict:
    """Model inputs of different keypoint counts stacked into one batch, zero-padded, with masks [B, M]."""
    M = max(p["image0"]["keypoints"].shape[1] for p in pairs)
    N = max(p["image1"]["keypoints"].shape[1] for p in pairs)

    def pad(t, n):
        return torch.cat([t, t.new_zeros((t.shape[0], n - t.shape[1]) + t.shape[2:])], 1)

    batch = {}
    for key, n in (("image0", M), ("image1", N)):
        batch[key] = {k: torch.cat([pad(p[key][k], n) for p in pairs]) for k in ("keypoints", "descriptors", "scores")}
        batch[key]["image_size"] = torch.cat([p[key]["image_size"] for p in pairs])
        batch[key]["mask"] = torch.stack([torch.arange(n) < p[key]["keypoints"].shape[1] for p in pairs])
    return batch


@pytest.fixture
def pair_factory():
    return random_pair


def textured_photo(seed: int, size=(900, 700)) -> "np.ndarray":
    """A procedural 'photo' with texture at several scales (never an evaluation image)."""
    import cv2
    import numpy as np

    rng = np.random.default_rng(seed)
    w, h = size
    img = np.zeros((h, w), np.float32)
    for sigma, weight in ((24, 0.5), (6, 0.3), (1.5, 0.2)):
        img += weight * cv2.GaussianBlur(rng.standard_normal((h, w)).astype(np.float32), (0, 0), sigma) * sigma
    img = (img - img.min()) / (img.max() - img.min() + 1e-6) * 200 + 20
    img = img.astype(np.uint8)
    for _ in range(60):
        c = tuple(int(v) for v in rng.integers(0, [w, h]))
        color = int(rng.integers(0, 255))
        if rng.random() < 0.5:
            cv2.circle(img, c, int(rng.integers(5, 40)), color, -1)
        else:
            cv2.rectangle(img, c, (c[0] + int(rng.integers(5, 60)), c[1] + int(rng.integers(5, 60))), color, -1)
    return img


@pytest.fixture(scope="session")
def graf_h3to1(tmp_path_factory):
    """The ground truth of graf3 -> graf1 (the inverse of opencv's H1to3p.xml), as a text file: for checking a
    matcher in the other image order."""
    import numpy as np

    from sam.eval.hpatches import read_homography

    assets = Path(__file__).resolve().parents[1] / "assets"
    path = tmp_path_factory.mktemp("graf") / "H3to1.txt"
    np.savetxt(path, np.linalg.inv(read_homography(assets / "H1to3p.xml")))
    return path


@pytest.fixture(scope="session")
def photo_dir(tmp_path_factory):
    """Four procedural photos in two 'sources' each (a photo and its dark variant)."""
    import cv2

    root = tmp_path_factory.mktemp("photos")
    for i in range(4):
        img = textured_photo(i)
        cv2.imwrite(str(root / f"scene{i}.png"), img)
        cv2.imwrite(str(root / f"scene{i}-dark.png"), (img * 0.6).astype("uint8"))
    return root


@pytest.fixture(scope="session")
def tiny_pairs(photo_dir, tmp_path_factory):
    """(train.h5, val.h5) with 24 + 8 pairs of 64 RootSIFT keypoints."""
    from sam.data.prepare import prepare_homography

    out = tmp_path_factory.mktemp("pairs")
    prepare_homography([photo_dir], out / "train.h5", 32, num_keypoints=64, seed=0, val_fraction=0.25,
                       val_out=out / "val.h5", min_texture=10)
    return out / "train.h5", out / "val.h5"
