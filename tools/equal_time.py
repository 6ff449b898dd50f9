"""In-loop validation F1 of training runs against their wall time, for equal-time lever comparisons:

    python tools/equal_time.py weights/sam_sift_lgstart_run/stage_a,weights/sam_sift_lgstart_run/stage_b \
        weights/sam_sift_lgstart_run/r2_arm

Each argument is one arm: run directories (their metrics.jsonl) joined by commas, run one after the other. Minutes
count from the arm's first logged step (one logging interval late), from the `time` of the training lines.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path


def arm_curve(run_dirs: list[Path]) -> list[tuple[float, int, float]]:
    """(minutes since the arm's first timed line, step, F1) for every validation line, stages in order."""
    t0, last, out = None, None, []
    for d in run_dirs:
        for line in (d / "metrics.jsonl").read_text().splitlines():
            m = json.loads(line)
            if "time" in m:
                last = m["time"]
                t0 = last if t0 is None else t0
            if "f1" in m and last is not None:
                out.append(((last - t0) / 60, int(m["step"]), float(m["f1"])))
    return out


def main():
    for arm in sys.argv[1:]:
        print(arm)
        for minutes, step, f1 in arm_curve([Path(p) for p in arm.split(",")]):
            print(f"  {minutes:6.1f} min  step {step:5d}  F1 {f1:5.1f}")


if __name__ == "__main__":
    main()
