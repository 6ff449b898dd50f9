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


def test_compare_gives_the_eval_corner_auc_and_its_interval(tmp_path):
    """Beside F1, the corner-error AUC@10 px as the evaluation's summary has it (failed estimates, null, count as
    never within 10 px), and a paired interval that holds a matcher whose homographies are all better."""
    rng = np.random.default_rng(4)
    base = [dict(p, corner_error=None if i % 7 == 0 else float(rng.uniform(0, 20))) for i, p in enumerate(_pairs(rng))]
    better = [dict(p, corner_error=0.5 * p["corner_error"] if p["corner_error"] is not None else None) for p in base]
    a, b = _report(tmp_path / "a.json", base), _report(tmp_path / "b.json", better)
    lib = paired_bootstrap(str(a), [str(b), str(a)])
    assert lib["base"]["auc10"] == pytest.approx(summarize(base)["auc@10px"])
    o, same = lib["others"]
    assert o["auc10_diff"] == pytest.approx(summarize(better)["auc@10px"] - summarize(base)["auc@10px"])
    assert 0 < o["auc10_low"] <= o["auc10_diff"] <= o["auc10_high"] and o["diff"] == 0.0
    assert same["auc10_low"] == same["auc10_high"] == 0.0
    lines = _run(a, b).stdout.strip().splitlines()
    assert f"AUC@10 px {summarize(base)['auc@10px']:.1f}" in lines[0]
    assert f"{o['auc10_diff']:+.1f} AUC@10 px [{o['auc10_low']:+.1f}, {o['auc10_high']:+.1f}]" in lines[1]
    # rows without the field (no homography was estimated): F1 only
    bare = [{k: v for k, v in p.items() if k != "corner_error"} for p in base]
    c = _report(tmp_path / "c.json", bare)
    assert "AUC" not in _run(c, c).stdout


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


def _swapped(per_pair: list[dict]) -> list[dict]:
    """The rows of the same pairs with the images exchanged, as `--reversed` names them."""
    return [dict(p, pair=" ".join(reversed(p["pair"].split(" ")))) for p in per_pair]


def test_both_image_orders_of_a_pair_are_one_sample(tmp_path):
    """A report pooled with its other image order holds each pair twice; the pair is drawn as one sample, so a twin
    with the same numbers leaves F1 and its bootstrap spread exactly as they were (as 80 pairs, not 160)."""
    rng = np.random.default_rng(3)
    rows = [dict(p, pair=f"a{i}.png b{i}.png") for i, p in enumerate(_pairs(rng, 80))]
    better = [dict(p, n_correct=p["n_pred"]) for p in rows]
    fwd, rev = _report(tmp_path / "f.json", rows, data="set"), _report(tmp_path / "r.json", _swapped(rows), data="set")
    bf, br = _report(tmp_path / "bf.json", better, data="set"), _report(tmp_path / "br.json", _swapped(better), data="set")
    alone, both = paired_bootstrap(str(fwd), [str(bf)]), paired_bootstrap(f"{fwd},{rev}", [f"{bf},{br}"])
    assert both["base"]["pairs"] == 80 and both["base"]["rows"] == 160
    assert both["base"]["f1"] == pytest.approx(alone["base"]["f1"]) and both["base"]["sd"] == pytest.approx(alone["base"]["sd"])
    assert both["others"][0]["low"] == pytest.approx(alone["others"][0]["low"])
    assert "(80 pairs in 160 rows, 4000 draws)" in _run(f"{fwd},{rev}", f"{bf},{br}").stdout


def _pose_report(path: Path, errors, source="data/parallax_val_m/index.npz") -> Path:
    from sam.eval.pose import summarize_pose
    from sam.eval.report import save_report

    rows = [{"name0": f"v{i}.png", "name1": f"w{i}.png", "error": float(e), "precision": 1.0, "matching_score": 1.0,
             "matches": 10} for i, e in enumerate(errors)]
    # written as eval pose writes it: a failed estimate's infinite error becomes null
    return save_report({"task": "pose", "megadepth_index": source, "per_pair": rows, "summary": summarize_pose(rows)}, path)


def test_compare_pose_reports_gives_the_eval_auc_and_intervals(tmp_path):
    """Pose reports: eval pose's exact AUC@5/10/20 of BASE, and each OTHER's differences with their intervals; a
    report pooled with its other image order is the AUC of all its rows, over as many pairs; a homography report
    beside a pose one is refused."""
    from sam.eval.bootstrap import paired_pose_bootstrap
    from sam.eval.pose import summarize_pose

    rng = np.random.default_rng(4)
    errors = rng.exponential(8.0, 60)
    errors[::9] = np.inf  # failed estimates
    base, better = _pose_report(tmp_path / "a.json", errors), _pose_report(tmp_path / "b.json", errors * 0.5)
    r = _run(base, better)
    assert r.exit_code == 0, r.output
    want = json.loads(base.read_text())["summary"]["auc"]
    assert f"pose AUC@5/10/20 {want['5']:.1f} / {want['10']:.1f} / {want['20']:.1f}" in r.stdout
    lib = paired_pose_bootstrap(str(base), [str(better)])
    assert lib["base"]["auc"] == pytest.approx([want[k] for k in ("5", "10", "20")])
    assert all(lo > 0 and lo <= d <= hi for d, lo, hi in zip(*(lib["others"][0][k] for k in ("diff", "low", "high"))))
    doc = json.loads(base.read_text())
    doc["per_pair"] = [dict(p, name0=p["name1"], name1=p["name0"]) for p in doc["per_pair"]]
    (tmp_path / "a_rev.json").write_text(json.dumps(doc))
    both = paired_pose_bootstrap(f"{base},{tmp_path / 'a_rev.json'}", [f"{base},{tmp_path / 'a_rev.json'}"])
    pooled = summarize_pose([{"error": e, "precision": 1.0, "matching_score": 1.0, "matches": 10}
                             for e in np.concatenate([errors, errors])])["auc"]
    assert both["base"]["auc"] == pytest.approx([pooled[k] for k in ("5", "10", "20")])
    assert both["base"]["pairs"] == 60 and both["base"]["rows"] == 120 and both["others"][0]["high"] == [0.0] * 3
    homography = _report(tmp_path / "h.json", _pairs(rng))
    _one_line_error(_run(base, homography), "is not an eval pose report")


def test_compare_pose_reports_over_ransac_seeds(tmp_path):
    """A report scored over several RANSAC seeds: BASE's AUC is its summary's (the mean of the seeds' AUCs), each
    pair is drawn with all its seeds, it compares with a one-seed report of the same pairs, and pooling it with a
    report of another seed count is refused in one line."""
    from sam.eval.bootstrap import paired_pose_bootstrap
    from sam.eval.pose import summarize_pose
    from sam.eval.report import save_report

    rng = np.random.default_rng(5)
    seeded = rng.exponential(8.0, (50, 4))
    seeded[::7, 1] = np.inf
    rows = [{"name0": f"v{i}.png", "name1": f"w{i}.png", "error": float(e[0]), "seed_errors": [float(x) for x in e],
             "precision": 1.0, "matching_score": 1.0, "matches": 10} for i, e in enumerate(seeded)]
    multi = save_report({"task": "pose", "megadepth_index": "data/parallax_val_m/index.npz", "per_pair": rows,
                         "summary": summarize_pose(rows)}, tmp_path / "m.json")
    one = _pose_report(tmp_path / "o.json", seeded[:, 0])
    lib = paired_pose_bootstrap(str(multi), [str(one), str(multi)])
    want = json.loads(multi.read_text())["summary"]["auc"]
    assert lib["base"]["auc"] == pytest.approx([want[k] for k in ("5", "10", "20")])
    assert lib["others"][1]["diff"] == [0.0] * 3 and lib["others"][1]["high"] == [0.0] * 3
    seed0 = json.loads(one.read_text())["summary"]["auc"]
    assert lib["others"][0]["auc"] == pytest.approx([seed0[k] for k in ("5", "10", "20")])
    assert all(s > 0 for s in lib["base"]["sd"])
    _one_line_error(_run(f"{multi},{one}", f"{multi},{one}"), "different numbers of RANSAC seeds")
