"""Data for the evaluation tests: synthetic training photos (never the evaluation images), tiny h5 pair
files, a tiny SAM, and a small HPatches-layout tree built from assets/graf1.png + H1to3p.xml."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

ASSETS = Path(__file__).resolve().parents[1] / "assets"


def synthetic_photo(seed: int, w: int = 800, h: int = 600) -> np.ndarray:
    """A textured grayscale picture: blurred noise with random discs, boxes and lines (plenty of SIFT)."""
    rng = np.random.default_rng(seed)
    noise = cv2.GaussianBlur((rng.random((h // 8, w // 8)) * 255).astype(np.uint8), (0, 0), 1)
    img = cv2.resize(noise, (w, h), interpolation=cv2.INTER_CUBIC)
    for _ in range(120):
        c, x, y = int(rng.integers(0, 256)), int(rng.integers(0, w)), int(rng.integers(0, h))
        kind = rng.integers(0, 3)
        if kind == 0:
            cv2.circle(img, (x, y), int(rng.integers(4, 40)), c, -1)
        elif kind == 1:
            cv2.rectangle(img, (x, y), (x + int(rng.integers(5, 60)), y + int(rng.integers(5, 60))), c, -1)
        else:
            cv2.line(img, (x, y), (int(rng.integers(0, w)), int(rng.integers(0, h))), c, int(rng.integers(1, 4)))
    return img


def make_pairs(folder: Path, name: str, seeds, num_pairs: int, num_keypoints: int, pair_seed: int = 0) -> Path:
    """An h5 pair file from synthetic photos, written with sam.data.prepare.write_pairs."""
    from sam.data.homography import HomographyConfig
    from sam.data.prepare import write_pairs

    folder.mkdir(parents=True, exist_ok=True)
    photos = []
    for s in seeds:
        p = folder / f"photo{s}.png"
        cv2.imwrite(str(p), synthetic_photo(s))
        photos.append(p)
    out = folder / name
    write_pairs(out, photos, num_pairs, num_keypoints, "rootsift", HomographyConfig(), seed=pair_seed)
    return out


def tiny_weights(path: Path, seed: int = 0, noise: float = 0.0, **conf) -> Path:
    """A tiny SAM (RootSIFT input, C=32, one layer) saved as safetensors, the one helper of the tests: random
    weights, or with nn_init=True (and a sharp alpha_init) one that starts at nearest-neighbour matching; `noise`
    perturbs every weight so that attention, grouping and masks all take part."""
    import torch

    from sam import SAM
    from sam.io.weights import save_weights

    torch.manual_seed(seed)
    model = SAM({"input_dim": 128, "descriptor_dim": 32, "n_layers": 1, "num_heads": 2, "sinkhorn_iterations": 10, **conf})
    if noise:
        with torch.no_grad():
            for p in model.parameters():
                p.add_(noise * torch.randn_like(p))
    save_weights(model, path, {"features": "rootsift"})
    return path


def graf_h13() -> np.ndarray:
    fs = cv2.FileStorage(str(ASSETS / "H1to3p.xml"), cv2.FILE_STORAGE_READ)
    H = fs.getNode("H13").mat()
    fs.release()
    return H


def build_hpatches_tree(root: Path, scale: float = 0.35) -> Path:
    """root/v_graf: graf1 vs the real graf3 (H1to3p) and 4 synthetic perspective warps;
    root/i_graf: graf1 vs 5 gain / gamma changes (identity H). Images downscaled by `scale`."""
    g1 = cv2.imread(str(ASSETS / "graf1.png"), cv2.IMREAD_COLOR)
    g3 = cv2.imread(str(ASSETS / "graf3.png"), cv2.IMREAD_COLOR)
    h, w = g1.shape[:2]
    size = (round(w * scale), round(h * scale))
    g1 = cv2.resize(g1, size, interpolation=cv2.INTER_AREA)
    g3 = cv2.resize(g3, size, interpolation=cv2.INTER_AREA)
    S = np.diag([scale, scale, 1.0])
    rng = np.random.default_rng(0)
    seqs = {"v_graf": [(g3, S @ graf_h13() @ np.linalg.inv(S))], "i_graf": []}
    W, H = size
    src = np.float32([[0, 0], [W, 0], [W, H], [0, H]])
    for _ in range(4):
        dst = src + rng.uniform(-0.12, 0.12, (4, 2)).astype(np.float32) * np.float32([W, H])
        Hk = cv2.getPerspectiveTransform(src, dst).astype(np.float64)
        seqs["v_graf"].append((cv2.warpPerspective(g1, Hk, size), Hk))
    for gain, gamma in [(0.6, 1.0), (1.0, 0.6), (1.0, 1.6), (1.3, 1.0), (0.8, 1.3)]:
        x = np.clip((g1.astype(np.float32) / 255) ** gamma * gain, 0, 1)
        seqs["i_graf"].append(((x * 255 + 0.5).astype(np.uint8), np.eye(3)))
    for name, items in seqs.items():
        d = root / name
        d.mkdir(parents=True)
        cv2.imwrite(str(d / "1.ppm"), g1)
        for k, (img, Hk) in enumerate(items, start=2):
            cv2.imwrite(str(d / f"{k}.ppm"), img)
            np.savetxt(d / f"H_1_{k}", Hk)
    return root
