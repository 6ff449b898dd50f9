"""Matcher benchmark with the performance goals of issue 9 checked at the end.

    python benchmarks/bench_matcher.py                      # full: 512..4096 keypoints, 5 repeats
    python benchmarks/bench_matcher.py -k 512,2048 -r 3     # quicker
    python benchmarks/bench_matcher.py --out bench.json

Same measurements as `samcli bench` (sam/eval/bench.py); the goals are for one pair on a 2-core CPU
with all cores free (SAM paper config, Sinkhorn included): <= 200 ms at 512 and <= 1.8 s at 2048
keypoints, peak memory < 2 GB at 4096, batched 8 x 512 >= 2x the throughput of 8 sequential calls.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sam.eval.bench import KEYPOINTS, format_report, run_bench

GOALS_MS = {512: 200.0, 2048: 1800.0}
GOAL_PEAK_MB = {4096: 2048.0}
GOAL_BATCH_RATIO = 2.0


def check_goals(report: dict) -> list[str]:
    lines = []
    for r in report["rows"]:
        if r["matcher"] != "sam":
            continue
        n = r["keypoints"]
        if n in GOALS_MS:
            ok = r["median_ms"] <= GOALS_MS[n]
            lines.append(f"{'PASS' if ok else 'MISS'} SAM {n} keypoints: {r['median_ms']:.0f} ms (goal <= {GOALS_MS[n]:.0f})")
        if n in GOAL_PEAK_MB:
            ok = r["peak_rss_mb"] < GOAL_PEAK_MB[n]
            lines.append(f"{'PASS' if ok else 'MISS'} SAM {n} keypoints: peak RSS {r['peak_rss_mb']:.0f} MB (goal < {GOAL_PEAK_MB[n]:.0f})")
    b = report.get("batching")
    if b:
        ok = b["throughput_ratio"] >= GOAL_BATCH_RATIO
        lines.append(f"{'PASS' if ok else 'MISS'} batched {b['batch']} x {b['keypoints']}: throughput x{b['throughput_ratio']:.2f} "
                     f"(goal >= {GOAL_BATCH_RATIO:.0f})")
    return lines


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-k", "--keypoints", default=",".join(map(str, KEYPOINTS)))
    ap.add_argument("--matchers", default="sam,superglue")
    ap.add_argument("-r", "--repeats", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--batch-keypoints", type=int, default=512)
    ap.add_argument("--e2e-keypoints", type=int, default=2048, help="0: skip")
    ap.add_argument("--no-flops", action="store_true")
    ap.add_argument("--no-sinkhorn", action="store_true", help="skip Sinkhorn alone (log reference vs exp path)")
    ap.add_argument("--weights", type=Path, default=None, help="time this SAM safetensors instead of random weights")
    ap.add_argument("--out", type=Path, default=None, help="JSON report")
    args = ap.parse_args(argv)
    try:
        sizes = [int(x) for x in args.keypoints.split(",") if x]
        report = run_bench(sizes, [m for m in args.matchers.split(",") if m], repeats=args.repeats, warmup=args.warmup,
                           threads=args.threads, batch=args.batch, batch_keypoints=args.batch_keypoints,
                           e2e_keypoints=args.e2e_keypoints or None, flops=not args.no_flops,
                           sinkhorn=not args.no_sinkhorn, weights=args.weights,
                           progress=lambda t: print(f"bench: {t}", file=sys.stderr, flush=True))
    except (ValueError, RuntimeError, OSError, KeyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(format_report(report))
    print()
    print("\n".join(check_goals(report)))
    if args.out:
        from sam.io.atomic import write_text_atomic

        write_text_atomic(args.out, json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
