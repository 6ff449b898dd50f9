"""tools/paired_bootstrap.py: the F1 of `samcli eval homography`, a paired interval, clear errors on bad input."""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

from sam.eval.metrics import summarize

ROOT = Path(__file__).resolve().parents[1]
TOOL = [sys.executable, str(ROOT / "tools" / "paired_bootstrap.py")]


def _report(path: Path, per_pair: list[dict], data="data/so/hard_val.h5") -> Path:
    path.write_text(json.dumps({"data": data, "per_pair": per_pair, "summary": summarize(per_pair)}))
    return path


def _pairs(rng, n=60):
    out = []
    for i in range(n):
        gt = int(rng.integers(1, 40))
        pred = int(rng.integers(0, 40))
        correct = min(pred, int(rng.integers(0, gt + 1)))
        out.append({"n_pred": max(pred, correct), "n_correct": correct, "n_gt": gt, "n_found": min(correct, gt),
                    "corner_error": None, "pair": f"{i:07d}"})
    return out


def _run(*args):
    return subprocess.run([*TOOL, *map(str, args)], capture_output=True, text=True, cwd=ROOT)


def test_bootstrap_gives_the_eval_f1_and_a_paired_interval(tmp_path):
    rng = np.random.default_rng(0)
    base = _pairs(rng)
    better = [dict(p, n_correct=p["n_pred"], n_found=min(p["n_pred"], p["n_gt"])) for p in base]  # every match right
    a, b = _report(tmp_path / "a.json", base), _report(tmp_path / "b.json", better)
    same = _report(tmp_path / "same.json", base)
    r = _run(a, same, b)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert f"F1 {summarize(base)['f1']:.1f}" in lines[0]
    assert "+0.0 F1, 95 % interval [+0.0, +0.0]" in lines[1]  # the same report: the paired draws cancel exactly
    diff, lo, hi = map(float, re.findall(r"([+-]\d+\.\d) F1, 95 % interval \[([+-]\d+\.\d), ([+-]\d+\.\d)\]", lines[2])[0])
    assert diff == round(summarize(better)["f1"] - summarize(base)["f1"], 1)
    assert 0 < lo <= diff <= hi


def test_bootstrap_refuses_other_pairs_and_bad_files(tmp_path):
    rng = np.random.default_rng(1)
    a = _report(tmp_path / "a.json", _pairs(rng))
    other_set = _report(tmp_path / "b.json", _pairs(rng), data="data/so/hard.h5")
    (tmp_path / "bad.json").write_text("not json")
    for args in ([a, other_set], [a, tmp_path / "missing.json"], [a, tmp_path / "bad.json"]):
        r = _run(*args)
        assert r.returncode == 2
        assert r.stderr.startswith("error:") and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert "Traceback" not in r.stderr


def test_reports_joined_by_commas_are_pooled(tmp_path):
    rng = np.random.default_rng(2)
    first, second = _pairs(rng, 30), _pairs(rng, 50)
    a1, a2 = _report(tmp_path / "a1.json", first), _report(tmp_path / "a2.json", second, data="data/so/hard_val2.h5")
    b1 = _report(tmp_path / "b1.json", [dict(p, n_correct=p["n_pred"]) for p in first])
    r = _run(f"{a1},{a2}", f"{b1},{a2}", a1)
    assert r.returncode == 2 and "not scored on the same pairs" in r.stderr  # a1 alone is not the pooled pairs
    r = _run(f"{a1},{a2}", f"{b1},{a2}")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert f"F1 {summarize(first + second)['f1']:.1f}" in lines[0] and "(80 pairs" in lines[0]
    pooled_diff = summarize([dict(p, n_correct=p["n_pred"]) for p in first] + second)["f1"] - summarize(first + second)["f1"]
    assert f"{pooled_diff:+.1f} F1" in lines[1]
