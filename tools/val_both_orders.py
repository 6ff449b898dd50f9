"""The trainer's quick validation (P / R / F1 at 3 px on the first N pairs, θ of the run's config) of checkpoints
in both pair orders: as stored and with the two images exchanged (README "Pair augmentation").
    python tools/val_both_orders.py --config configs/cpu_aliked_parallax.yaml --data data/aliked/val.h5 CKPT ..."""
import argparse

import torch

from sam.config import load_config
from sam.data import build_dataset
from sam.data.augment import swap_images
from sam.model import SAM
from sam.train.loop import initial_weights, validate


class Swapped(torch.utils.data.Dataset):
    def __init__(self, dataset):
        self.dataset = dataset

    def __len__(self):
        return len(self.dataset)

    def __getitem__(self, i):
        return swap_images(self.dataset[i])


parser = argparse.ArgumentParser()
parser.add_argument("weights", nargs="+")
parser.add_argument("--config", required=True)
parser.add_argument("--data", required=True)
parser.add_argument("--pairs", type=int, default=200)
parser.add_argument("--threads", type=int, default=1)
args = parser.parse_args()
torch.set_num_threads(args.threads)
cfg = load_config(args.config)
data = build_dataset(args.data, cfg)
print("| weights | as stored P / R / F1 | swapped P / R / F1 | mean F1 |")
print("|---|---|---|---|")
for path in args.weights:
    model = SAM(cfg["model"])
    model.load_state_dict(initial_weights(path, model))
    with torch.no_grad():
        a, b = (validate(model, d, args.pairs, 8, torch.device("cpu"), cfg["data"]["mask_padding"]) for d in (data, Swapped(data)))
    fmt = lambda r: f"{r['precision']:.1f} / {r['recall']:.1f} / {r['f1']:.1f}"
    print(f"| {path} | {fmt(a)} | {fmt(b)} | {(a['f1'] + b['f1']) / 2:.1f} |", flush=True)
