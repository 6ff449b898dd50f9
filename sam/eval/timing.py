"""The one timer of `samcli bench` and `samcli eval efficiency`: wall and process-CPU time of repeated calls
after untimed warm-up calls, synchronising CUDA around each."""
from __future__ import annotations

import statistics
import time

import torch


def _sync(device) -> None:
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()


def time_calls(fn, repeats: int, warmup: int, device="cpu") -> tuple[float, list[float], float]:
    """(median wall seconds, wall seconds of each repeat, median process CPU seconds) of `fn()`. CPU time counts
    every thread of this process and not the time it waited for a core: on a machine shared with other work,
    CPU time / threads estimates the wall time the machine would give when free."""
    if repeats < 1:
        raise ValueError("repeats must be at least 1")
    for _ in range(warmup):
        fn()
    times, cpu = [], []
    for _ in range(repeats):
        _sync(device)
        c, t = time.process_time(), time.perf_counter()
        fn()
        _sync(device)
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return statistics.median(times), times, statistics.median(cpu)
