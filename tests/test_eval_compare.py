"""`samcli eval compare` (sam.eval.bootstrap): the F1 of `samcli eval homography`, a paired interval, reports joined
by commas pooled, and one clear line on stderr for bad input."""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from sam.eval.bootstrap import paired_bootstrap
from sam.eval.metrics import summarize
from samcli.main import app


def _report(path: Path, per_pair: list[dict], data="data/so/hard_val.h5", kind="homography") -> Path:
    path.write_text(json.dumps({"kind": kind, "data": data, "per_pair": per_pair, "summary": summarize(per_pair)}))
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
    return CliRunner().invoke(app, ["eval", "compare", *map(str, args)])


def _one_line_error(r, contains=""):
    assert r.exit_code == 1, r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and contains in lines[0], r.stderr
    assert "Traceback" not in r.output and r.stdout == ""


def test_compare_gives_the_eval_f1_and_a_paired_interval(tmp_path):
    rng = np.random.default_rng(0)
    base = _pairs(rng)
    better = [dict(p, n_correct=p["n_pred"], n_found=min(p["n_pred"], p["n_gt"])) for p in base]  # every match right
    a, b = _report(tmp_path / "a.json", base), _report(tmp_path / "b.json", better)
    same = _report(tmp_path / "same.json", base)
    r = _run(a, same, b)
    assert r.exit_code == 0, r.output
    lines = r.stdout.strip().splitlines()
    assert f"F1 {summarize(base)['f1']:.1f}" in lines[0] and "(60 pairs, 4000 draws)" in lines[0]
    assert "+0.0 F1, 95 % interval [+0.0, +0.0]" in lines[1]  # the same report: the paired draws cancel exactly
    diff, lo, hi = map(float, re.findall(r"([+-]\d+\.\d) F1, 95 % interval \[([+-]\d+\.\d), ([+-]\d+\.\d)\]", lines[2])[0])
    assert diff == round(summarize(better)["f1"] - summarize(base)["f1"], 1)
    assert 0 < lo <= diff <= hi
    # the library gives the same numbers; the seed and the number of draws are the options'
    lib = paired_bootstrap(str(a), [str(same), str(b)])
    assert lib["base"]["f1"] == pytest.approx(summarize(base)["f1"]) and lib["others"][0]["low"] == 0.0
    assert paired_bootstrap(str(a), [str(b)], draws=300, seed=1)["others"][0]["low"] != lib["others"][1]["low"]
    assert "(60 pairs, 300 draws)" in _run(a, b, "--draws", 300).stdout


def test_compare_refuses_other_pairs_and_bad_files(tmp_path):
    rng = np.random.default_rng(1)
    a = _report(tmp_path / "a.json", _pairs(rng))
    other_set = _report(tmp_path / "b.json", _pairs(rng), data="data/so/hard.h5")
    pose = _report(tmp_path / "pose.json", _pairs(rng), kind="pose")
    (tmp_path / "bad.json").write_text("not json")
    (tmp_path / "list.json").write_text("[1, 2]")
    (tmp_path / "rows.json").write_text(json.dumps({"kind": "homography", "data": "x.h5", "per_pair": [{"n_gt": 3}]}))
    for args, contains in (([a, other_set], "not scored on the same pairs"),
                           ([a, tmp_path / "missing.json"], "report not found"),
                           ([a, tmp_path / "bad.json"], "not a JSON report"),
                           ([a, tmp_path / "list.json"], "not a JSON report"),
                           ([a, pose], "not an eval homography report (kind: pose)"),
                           ([a, tmp_path / "rows.json"], "not an eval homography report"),
                           ([a, a, "--draws", "0"], "")):
        r = _run(*args)
        if "--draws" in args:  # typer's own check of the range: a usage error, exit 2, no traceback
            assert r.exit_code == 2 and "Traceback" not in r.output
            continue
        _one_line_error(r, contains)
    r = _run(a)
    assert r.exit_code == 2 and "Missing argument" in r.output and "Traceback" not in r.output


def test_reports_joined_by_commas_are_pooled(tmp_path):
    rng = np.random.default_rng(2)
    first, second = _pairs(rng, 30), _pairs(rng, 50)
    a1, a2 = _report(tmp_path / "a1.json", first), _report(tmp_path / "a2.json", second, data="data/so/hard_val2.h5")
    b1 = _report(tmp_path / "b1.json", [dict(p, n_correct=p["n_pred"]) for p in first])
    _one_line_error(_run(f"{a1},{a2}", f"{b1},{a2}", a1), "not scored on the same pairs")  # a1 alone is not the pool
    r = _run(f"{a1},{a2}", f"{b1},{a2}")
    assert r.exit_code == 0, r.output
    lines = r.stdout.strip().splitlines()
    assert f"F1 {summarize(first + second)['f1']:.1f}" in lines[0] and "(80 pairs" in lines[0]
    pooled_diff = summarize([dict(p, n_correct=p["n_pred"]) for p in first] + second)["f1"] - summarize(first + second)["f1"]
    assert f"{pooled_diff:+.1f} F1" in lines[1]
