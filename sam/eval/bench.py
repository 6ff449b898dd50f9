"""Matcher speed benchmark (`samcli bench`, benchmarks/bench_matcher.py).

One run measures, on this machine and with the same thread count:
- the fp32 GEMM throughput (2048^3 matmul), the yardstick for achieved FLOP/s;
- per matcher (SAM paper config, the SuperGlue-style reference) and keypoint count: median forward
  time of one pair (Sinkhorn and mutual matching included, torch.inference_mode), executed matmul FLOPs
  (torch's FlopCounterMode, flash attention included) and peak memory: each size runs in a fresh
  subprocess and reports its ru_maxrss before and after the forward passes;
- SAM batched (8 pairs in one call) vs 8 sequential calls at 512 keypoints;
- the Sinkhorn layer alone, log-space reference vs exp-domain path, on scores with a trained
  matcher's spread (random-weight models score near 0, where the reference is not in its slow regime);
- end to end per pair as in match-pairs: image loading, SIFT extraction, SAM matching and RANSAC with
  `sam.matching.Matcher` on a randomly initialised model (input_dim 128) saved to a temp safetensors.

`weights=PATH` times a real SAM safetensors instead of the random paper-config SAM (and uses it end to
end); the SuperGlue-style reference always has random weights.

Inputs are structured (image 1 = a permuted noisy copy of image 0 plus outliers), 640x480 images.
"""
from __future__ import annotations

import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from ..precision import cpu_has_fast_bf16
from .timing import time_calls

KEYPOINTS = (512, 1024, 2048, 4096)
# sam: inference_dtype auto (bf16 where the CPU has AMX/AVX512-BF16); sam_fp32: the fp32 reference numerics;
# sam_ref: SAM with the reference (training) code path; lightglue: pretrained LightGlue-ALIKED, adaptive depth
# and width as its package ships it; lightglue_full: every layer on every point.
MATCHERS = ("sam", "sam_fp32", "superglue", "sam_ref", "lightglue", "lightglue_full", "sam_onnx", "sam_onnx_int8")
# runtimes of `--runtime`: torch keeps the SAM rows asked for; onnx adds SAM's exported graph on onnxruntime, fp32
# (sam_onnx) and with int8 dynamic quantization of its weights (sam_onnx_int8, onnxruntime.quantization)
RUNTIMES = ("torch", "onnx")
ONNX_MATCHERS = ("sam_onnx", "sam_onnx_int8")
INPUTS = ("structured", "graf")
RESULT_TAG = "SAM_BENCH_RESULT "
ASSETS = Path(__file__).resolve().parents[2] / "assets"


# ----------------------------------------------------------------------------------------- inputs
def structured_pair(num_keypoints: int, input_dim: int, batch: int = 1, seed: int = 0, inliers: float = 0.7,
                    noise: float = 0.3, size=(640.0, 480.0)) -> dict:
    """Model input where image 1 is a permuted noisy copy of image 0 for a fraction `inliers` of the
    points (the rest random), so that matches exist. Descriptors unit-norm (noise of norm ~`noise`
    before renormalising), keypoints moved by ~1 px, scores uniform."""
    g = torch.Generator().manual_seed(seed)
    B, n = batch, num_keypoints
    wh = torch.tensor(size)
    k0 = torch.rand(B, n, 2, generator=g) * wh
    d0 = torch.nn.functional.normalize(torch.randn(B, n, input_dim, generator=g), dim=-1)
    k1 = torch.rand(B, n, 2, generator=g) * wh
    d1 = torch.nn.functional.normalize(torch.randn(B, n, input_dim, generator=g), dim=-1)
    n_in = int(n * inliers)
    for b in range(B):
        src, dst = torch.randperm(n, generator=g)[:n_in], torch.randperm(n, generator=g)[:n_in]
        k1[b, dst] = k0[b, src] + torch.randn(n_in, 2, generator=g)
        d1[b, dst] = torch.nn.functional.normalize(d0[b, src] + noise * torch.randn(n_in, input_dim, generator=g) / input_dim ** 0.5,
                                                  dim=-1)
    sizes = wh[None].expand(B, 2).clone()
    return {"image0": {"keypoints": k0, "descriptors": d0, "scores": torch.rand(B, n, generator=g), "image_size": sizes},
            "image1": {"keypoints": k1, "descriptors": d1, "scores": torch.rand(B, n, generator=g), "image_size": sizes}}


def graf_pair(num_keypoints: int) -> dict:
    """Model input of real keypoints: ALIKED (up to `num_keypoints`, detection threshold 0 so that every
    size is reached) on assets/graf1.png and graf3.png, the pair LightGlue's timings are quoted on."""
    from ..features.aliked import ALIKEDExtractor

    import cv2

    from ..features.base import pair_input

    ex = ALIKEDExtractor(num_keypoints, detection_threshold=0.0)
    return pair_input(*(ex.extract(cv2.imread(str(ASSETS / n), cv2.IMREAD_GRAYSCALE)) for n in ("graf1.png", "graf3.png")))


class _PeerTimed(torch.nn.Module):
    """A pretrained LightGlue with SAM's call signature and a `conf["input_dim"]`, for the timing loop."""

    def __init__(self, adaptive: bool):
        super().__init__()
        from ..peers import load_lightglue

        self.lg = load_lightglue("lightglue", adaptive=adaptive)
        self.conf = {"input_dim": self.lg.conf.input_dim}

    def forward(self, data):
        strip = lambda im: {k: im[k] for k in ("keypoints", "descriptors", "image_size")}  # noqa: E731
        return self.lg({"image0": strip(data["image0"]), "image1": strip(data["image1"])})


class _OnnxTimed:
    """SAM on onnxruntime (sam.onnx.runtime.OnnxSAM, fp32 or int8-quantized weights) for the timing loop; `session`
    is onnxruntime's, for its profiler."""

    def __init__(self, weights, int8: bool, threads: int | None, input_dim: int | None = None):
        from ..onnx.runtime import OnnxSAM, cached_model, quantized_model

        if weights is None:  # the random paper-config SAM, saved once into the ONNX cache to be exported there
            weights = _random_sam_weights(input_dim)
        path = cached_model(weights)
        self.model = OnnxSAM(quantized_model(path) if int8 else path, threads=threads)
        self.conf, self.session = self.model.conf, self.model.session

    def __call__(self, data):
        return self.model(data)

    def eval(self):
        return self


def _random_sam_weights(input_dim: int | None):
    from ..io.weights import save_weights
    from ..model import SAM
    from ..onnx.runtime import cache_dir

    path = cache_dir() / f"random_paper_sam_{input_dim or 256}.safetensors"
    if not path.is_file():
        torch.manual_seed(0)
        save_weights(SAM(**({"input_dim": input_dim} if input_dim else {})), path, {"features": "none"})
    return path


def expand_runtimes(matchers, runtimes) -> list[str]:
    """The matcher rows of `--matchers` for `--runtime` (comma lists): torch keeps SAM's PyTorch rows, onnx adds
    sam_onnx and sam_onnx_int8 after them (once); rows of other matchers are kept either way."""
    runtimes = [r for r in runtimes if r]
    for r in runtimes:
        if r not in RUNTIMES:
            raise ValueError(f"unknown runtime '{r}': choose from {', '.join(RUNTIMES)}")
    torch_sam = ("sam", "sam_fp32", "sam_ref")
    out = [m for m in matchers if "torch" in runtimes or m not in torch_sam]
    if "onnx" in runtimes:
        at = max([i + 1 for i, m in enumerate(out) if m in torch_sam] or [0])
        out[at:at] = [m for m in ONNX_MATCHERS if m not in out]
    return out


def onnx_profile(timed, data: dict, prefix: str, top: int = 8) -> list[dict]:
    """onnxruntime's profiler on two calls of an _OnnxTimed (a second session on its file, profiling on) -> [{"op":
    node type, "ms": time per call, "share": of all nodes' time}] of the `top` node types."""
    import copy

    from ..onnx.runtime import session

    profiled = copy.copy(timed.model)
    profiled.session = session(timed.model.path, torch.get_num_threads(), profile=prefix)
    profiled(data)
    profiled(data)
    trace = Path(profiled.session.end_profiling())
    per_op: dict = {}
    for e in json.loads(trace.read_text()):
        if e.get("cat") == "Node" and e.get("name", "").endswith("_kernel_time"):
            op = e.get("args", {}).get("op_name", "?")
            per_op[op] = per_op.get(op, 0.0) + e.get("dur", 0) / 2000.0  # us over two calls -> ms per call
    trace.unlink(missing_ok=True)
    total = sum(per_op.values()) or 1.0
    rows = sorted(({"op": k, "ms": v, "share": v / total} for k, v in per_op.items()), key=lambda r: -r["ms"])
    return rows[:top]


def build_matcher(name: str, seed: int = 0, weights=None, input_dim: int | None = None):
    """The paper-config SAM (sam_fp32: float32 network; sam_ref: with fast_inference off and log-space
    Sinkhorn, i.e. the code path training uses), the SuperGlue-style reference, or pretrained LightGlue-ALIKED
    (lightglue, lightglue_full); random SAM / SuperGlue weights, eval mode. `weights`: a SAM safetensors file
    to time instead of the random paper-config model (SAM rows only); `input_dim`: the random SAM's."""
    torch.manual_seed(seed)
    if name in ("sam", "sam_fp32", "sam_ref"):
        from ..model import SAM

        ref = {"sam": {}, "sam_fp32": {"inference_dtype": "float32"},
               "sam_ref": {"fast_inference": False, "sinkhorn_mode": "log", "inference_dtype": "float32"}}[name]
        if weights:
            from ..model import load_sam

            return load_sam(weights, **ref)[0]
        return SAM(**ref, **({"input_dim": input_dim} if input_dim else {})).eval()
    if name in ("lightglue", "lightglue_full"):
        return _PeerTimed(adaptive=name == "lightglue").eval()
    if name in ONNX_MATCHERS:
        return _OnnxTimed(weights, name == "sam_onnx_int8", torch.get_num_threads(), input_dim)
    if name == "superglue":
        from .superglue_ref import SuperGlueReference

        return SuperGlueReference().eval()
    raise ValueError(f"unknown matcher '{name}': choose from {', '.join(MATCHERS)}")


# ---------------------------------------------------------------------------------- measurements
def gemm_flops_per_second(n: int = 2048, repeats: int = 5, dtype=torch.float32) -> tuple[float, float]:
    """Measured matmul throughput in `dtype` with the current thread count: (FLOP per wall second,
    FLOP per process CPU second). The bf16 one is the peak a bf16-autocast network can approach (AMX)."""
    a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
    med, _, cpu = time_calls(lambda: a @ b, repeats, 2)
    return 2 * n ** 3 / med, 2 * n ** 3 / max(cpu, 1e-9)


def _percent(fraction) -> str:
    return f"{100 * fraction:.0f}%" if fraction is not None else "-"


def _bf16_peak_text(gflops) -> str:
    return f"{gflops:.0f} GFLOP/s" if gflops else "not measured (no fast bf16 on this CPU: auto runs fp32)"


def count_flops(model, data: dict) -> int:
    """Executed matmul / conv / attention FLOPs of one forward (torch's FlopCounterMode, plus the CPU
    flash-attention kernel, which it does not know)."""
    from torch.utils.flop_counter import FlopCounterMode, sdpa_flop_count

    def cpu_flash(query_shape, key_shape, value_shape, *args, out_shape=None, **kwargs):
        return sdpa_flop_count(query_shape, key_shape, value_shape)

    mapping = {}
    op = getattr(torch.ops.aten, "_scaled_dot_product_flash_attention_for_cpu", None)
    if op is not None:
        mapping[op] = cpu_flash
    counter = FlopCounterMode(display=False, custom_mapping=mapping)
    with torch.inference_mode(), counter:
        model(data)
    return int(counter.get_total_flops())


def _maxrss_bytes() -> int:
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(r) * (1 if sys.platform == "darwin" else 1024)


def measure_matcher(name: str, num_keypoints: int, repeats: int, warmup: int, flops: bool = True, weights=None,
                    inputs: str = "structured", profile: bool = False) -> dict:
    """One matcher at one size, in this process (call it in a fresh one for a clean peak memory).
    inputs: structured (synthetic, `structured_pair`) or graf (real ALIKED keypoints, `graf_pair`)."""
    if inputs == "graf":
        data = graf_pair(num_keypoints)
        model = build_matcher(name, weights=weights, input_dim=data["image0"]["descriptors"].shape[-1])
    else:
        model = build_matcher(name, weights=weights)
        data = structured_pair(num_keypoints, model.conf["input_dim"])
    num_keypoints = int(data["image0"]["keypoints"].shape[1])
    rss_before = _maxrss_bytes()
    with torch.inference_mode():
        med, times, cpu = time_calls(lambda: model(data), repeats, warmup)
        out = model(data)
    rss_after = _maxrss_bytes()
    row = {"matcher": name, "keypoints": num_keypoints, "median_ms": 1000 * med, "min_ms": 1000 * min(times),
           "cpu_ms": 1000 * cpu, "repeats": repeats, "matches": int((out["matches0"] >= 0).sum()),
           "peak_rss_mb": rss_after / 2 ** 20, "forward_peak_mb": (rss_after - rss_before) / 2 ** 20}
    if name in ONNX_MATCHERS:  # agreement with PyTorch fp32 on the same input; FLOPs are torch's counter: not here
        reference = build_matcher("sam_fp32", weights=weights, input_dim=data["image0"]["descriptors"].shape[-1])
        with torch.inference_mode():
            ref = reference(data)["matches0"]
        row["agreement_with_torch_fp32"] = float((ref == out["matches0"]).float().mean())
        row["torch_fp32_matches"] = int((ref >= 0).sum())
        if profile:
            row["onnx_profile"] = onnx_profile(model, data, str(Path(tempfile.gettempdir()) / f"sam_ort_{os.getpid()}"))
        flops = False
    if flops:
        row["gflop"] = count_flops(model, data) / 1e9
        row["gflops_per_s"] = row["gflop"] / med
    return row


def measure_batching(num_keypoints: int = 512, batch: int = 8, repeats: int = 3, warmup: int = 1, weights=None) -> dict:
    """SAM: one call on `batch` pairs vs `batch` sequential single-pair calls (same pairs, same results)."""
    model = build_matcher("sam", weights=weights)
    data = structured_pair(num_keypoints, model.conf["input_dim"], batch=batch)
    singles = [{k: {kk: vv[i:i + 1] for kk, vv in im.items()} for k, im in data.items()} for i in range(batch)]
    with torch.inference_mode():
        t_batch, _, c_batch = time_calls(lambda: model(data), repeats, warmup)
        t_seq, _, c_seq = time_calls(lambda: [model(s) for s in singles], repeats, warmup)
        same = all(torch.equal(model(data)["matches0"][i], model(s)["matches0"][0]) for i, s in enumerate(singles))
    return {"keypoints": num_keypoints, "batch": batch, "batched_ms": 1000 * t_batch, "sequential_ms": 1000 * t_seq,
            "batched_pairs_per_s": batch / t_batch, "sequential_pairs_per_s": batch / t_seq,
            "throughput_ratio": t_seq / t_batch, "batched_cpu_ms": 1000 * c_batch, "sequential_cpu_ms": 1000 * c_seq,
            "cpu_ratio": c_seq / c_batch, "same_matches": bool(same)}


def measure_end_to_end(max_keypoints: int = 2048, repeats: int = 3, warmup: int = 1, image0=None, image1=None,
                       weights=None) -> dict:
    """Per pair as in match-pairs: load + RootSIFT + SAM (random init, input_dim 128, from a temp
    safetensors through sam.matching.Matcher; or `weights`) + RANSAC. Median seconds of each stage."""
    from ..io.weights import save_weights
    from ..matching import Matcher
    from ..model import SAM

    image0 = Path(image0) if image0 else ASSETS / "graf1.png"
    image1 = Path(image1) if image1 else ASSETS / "graf3.png"
    for p in (image0, image1):
        if not p.is_file():
            raise FileNotFoundError(f"benchmark image not found: {p}")
    with tempfile.TemporaryDirectory() as tmp:
        if weights is None:
            torch.manual_seed(0)
            # nn_init with a sharp score scale: random weights that still match RootSIFT, so RANSAC runs too.
            model = SAM(input_dim=128, nn_init=True, alpha_init=400.0)
            weights = Path(tmp) / "random_sam.safetensors"
            save_weights(model, weights, {"features": "rootsift"})
        matcher = Matcher(weights, max_keypoints=max_keypoints)
        for _ in range(warmup):
            matcher.match(image0, image1)
        results, totals, cpu = [], [], []
        for _ in range(repeats):
            c, t = time.process_time(), time.perf_counter()
            results.append(matcher.match(image0, image1))
            totals.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
    stages = {k: 1000 * statistics.median(r.timings[k] for r in results) for k in results[0].timings}
    last = results[-1]
    return {"images": [image0.name, image1.name], "max_keypoints": max_keypoints, "repeats": repeats,
            "total_ms": 1000 * statistics.median(totals), "cpu_ms": 1000 * statistics.median(cpu), "stages_ms": stages,
            "keypoints": [int(len(last.keypoints0)), int(len(last.keypoints1))], "matches": int(len(last.pairs)),
            "inliers": int(last.inliers.sum()) if last.inliers is not None else None}


def wide_scores(num_keypoints: int, seed: int = 0, dim: int = 64, inliers: float = 0.7) -> torch.Tensor:
    """[1, n, n] scores with a trained matcher's spread (about -75 .. 200: scaled dot products of
    features, image 1 a noisy permuted copy): most of exp(score - row max) underflows fp32, the regime
    where the log-space reference's exp() takes its slow path. Random-weight models score near 0."""
    g = torch.Generator().manual_seed(seed)
    n = num_keypoints
    f0, f1 = torch.randn(1, n, dim, generator=g), torch.randn(1, n, dim, generator=g)
    k = int(n * inliers)
    src, dst = torch.randperm(n, generator=g)[:k], torch.randperm(n, generator=g)[:k]
    f1[0, dst] = f0[0, src] + 0.3 * torch.randn(k, dim, generator=g)
    return 2.0 * (f0 @ f1.transpose(1, 2))


def measure_sinkhorn(num_keypoints: int, repeats: int = 3, iterations: int = 100, log_max_keypoints: int = 2048) -> dict:
    """100 iterations of the log-space reference vs the exp-domain path on `wide_scores`: median ms,
    CPU ms and the largest |log P| difference (the reference is skipped above log_max_keypoints)."""
    from ..model.sinkhorn import exp_optimal_transport, log_optimal_transport

    scores, bin_ = wide_scores(num_keypoints), torch.tensor(1.0)
    row = {"keypoints": num_keypoints, "iterations": iterations,
           "score_range": [float(scores.min()), float(scores.max())]}
    with torch.inference_mode():
        t, _, c = time_calls(lambda: exp_optimal_transport(scores, bin_, iterations), repeats, 1)
        row.update(exp_ms=1000 * t, exp_cpu_ms=1000 * c)
        if num_keypoints <= log_max_keypoints:
            t, _, c = time_calls(lambda: log_optimal_transport(scores, bin_, iterations), repeats, 0)
            diff = (exp_optimal_transport(scores, bin_, iterations) - log_optimal_transport(scores, bin_, iterations)).abs()
            row.update(log_ms=1000 * t, log_cpu_ms=1000 * c, max_abs_diff=float(diff.max()))
    return row


# ------------------------------------------------------------------------------- orchestration
def _run_worker(task: dict, threads: int | None, timeout: float | None = None) -> dict:
    """Run one measurement in a fresh interpreter (clean peak RSS), return its result dict."""
    env = dict(os.environ)
    if threads:
        env["OMP_NUM_THREADS"] = env["MKL_NUM_THREADS"] = str(threads)
    cmd = [sys.executable, "-m", "sam.eval.bench", json.dumps({**task, "threads": threads})]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout,
                          cwd=str(Path(__file__).resolve().parents[2]))
    for line in proc.stdout.splitlines():
        if line.startswith(RESULT_TAG):
            return json.loads(line[len(RESULT_TAG):])
    tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
    raise RuntimeError(f"benchmark worker {task['kind']} failed: {tail}")


def _worker(task: dict) -> dict:
    if task.get("threads"):
        torch.set_num_threads(int(task["threads"]))
    kind = task["kind"]
    if kind == "matcher":
        return measure_matcher(task["matcher"], task["keypoints"], task["repeats"], task["warmup"], task.get("flops", True),
                               task.get("weights"), task.get("inputs", "structured"), task.get("profile", False))
    if kind == "batching":
        return measure_batching(task["keypoints"], task["batch"], task["repeats"], task["warmup"], task.get("weights"))
    if kind == "sinkhorn":
        return measure_sinkhorn(task["keypoints"], task["repeats"])
    if kind == "e2e":
        return measure_end_to_end(task["max_keypoints"], task["repeats"], task["warmup"], weights=task.get("weights"))
    raise ValueError(f"unknown benchmark task {kind!r}")


def machine_info() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "threads": torch.get_num_threads(), "torch": torch.__version__,
            "python": platform.python_version(), "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}


def run_bench(keypoints=KEYPOINTS, matchers=("sam", "superglue"), repeats: int = 5, warmup: int = 1, threads: int | None = None,
              batch: int = 8, batch_keypoints: int = 512, e2e_keypoints: int | None = 2048, flops: bool = True,
              sinkhorn: bool = True, weights=None, progress=None, inputs: str = "structured", runtimes=("torch",),
              onnx_profile: bool = False) -> dict:
    """The whole benchmark; `progress(text)` is called before each step. Returns a JSON-able report.
    `weights`: time this SAM safetensors instead of the random paper-config SAM. `inputs`: every matcher on
    the same synthetic pairs (structured) or on the same ALIKED keypoints of graf1/graf3 (graf)."""
    if inputs not in INPUTS:
        raise ValueError(f"unknown inputs '{inputs}': choose from {', '.join(INPUTS)}")
    if repeats < 1 or warmup < 0:
        raise ValueError("repeats must be >= 1 and warmup >= 0")
    for n in keypoints:
        if int(n) < 1:
            raise ValueError(f"keypoint counts must be positive, not {n}")
    matchers = expand_runtimes(list(matchers), list(runtimes))
    for m in matchers:
        if m not in MATCHERS:
            raise ValueError(f"unknown matcher '{m}': choose from {', '.join(MATCHERS)}")
    if any(m in ONNX_MATCHERS for m in matchers):
        from ..onnx.runtime import check_runtime

        check_runtime("onnx")
    if weights:  # a file or a shipped model's name, resolved once for the subprocesses
        from ..io.weights import weights_path

        weights = str(weights_path(weights).resolve())
    if threads:
        torch.set_num_threads(int(threads))
    say = progress or (lambda text: None)
    gemm_bf16 = None
    if cpu_has_fast_bf16():  # the rule of inference_dtype auto: only there does any network run bf16
        say("fp32 and bf16 GEMM throughput")
        gemm_bf16 = gemm_flops_per_second(dtype=torch.bfloat16)[0]
    else:  # emulated bf16 (no AMX / AVX512-BF16) runs at ~1 GFLOP/s: minutes for one 2048^3 product, and no network uses it
        say("fp32 GEMM throughput (this CPU has no fast bf16: its bf16 peak is not measured)")
    gemm, gemm_cpu = gemm_flops_per_second()
    rows = []
    for m in matchers:
        for n in keypoints:
            say(f"{m} at {n} keypoints")
            row = _run_worker({"kind": "matcher", "matcher": m, "keypoints": int(n), "repeats": repeats,
                               "warmup": warmup, "flops": flops, "weights": weights if m.startswith("sam") else None,
                               "inputs": inputs if m != "superglue" else "structured", "profile": onnx_profile}, threads)
            if flops and "gflop" in row:
                row["gemm_fraction"] = row["gflops_per_s"] * 1e9 / gemm
                row["gemm_fraction_cpu"] = row["gflop"] / (row["cpu_ms"] / 1000) * 1e9 / gemm_cpu
                if gemm_bf16:
                    row["gemm_bf16_fraction"] = row["gflops_per_s"] * 1e9 / gemm_bf16
            rows.append(row)
    report = {"kind": "bench", "machine": machine_info(), "gemm_gflops_per_s": gemm / 1e9, "inputs": inputs,
              "gemm_bf16_gflops_per_s": gemm_bf16 / 1e9 if gemm_bf16 else None,
              "gemm_gflop_per_cpu_s": gemm_cpu / 1e9, "rows": rows, "sam_weights": weights or "random (paper config)"}
    if sinkhorn:
        report["sinkhorn"] = []
        for n in keypoints:
            say(f"Sinkhorn, log-space reference vs exp-domain, {n} keypoints")
            report["sinkhorn"].append(_run_worker({"kind": "sinkhorn", "keypoints": int(n), "repeats": repeats}, threads))
    if batch and batch > 1:
        say(f"batched vs sequential: {batch} pairs at {batch_keypoints} keypoints")
        report["batching"] = _run_worker({"kind": "batching", "keypoints": batch_keypoints, "batch": batch,
                                          "repeats": repeats, "warmup": warmup, "weights": weights}, threads)
    if e2e_keypoints:
        say(f"end to end: SIFT + SAM at {e2e_keypoints} keypoints")
        report["end_to_end"] = _run_worker({"kind": "e2e", "max_keypoints": e2e_keypoints, "repeats": repeats,
                                            "warmup": warmup, "weights": weights}, threads)
    report["machine"]["load_average_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    return report


def format_report(report: dict) -> str:
    """Markdown tables of a `run_bench` report."""
    mach = report["machine"]
    lines = [f"SAM weights: {report.get('sam_weights', 'random (paper config)')}. Inputs: "
             f"{'ALIKED keypoints of graf1/graf3 (SuperGlue ref.: synthetic)' if report.get('inputs') == 'graf' else 'synthetic structured pairs'}.",
             f"Machine: {mach['cpu']}, {mach['cores']} cores, {mach['threads']} torch threads, torch {mach['torch']}; "
             f"load average at start {', '.join(f'{x:.1f}' for x in mach.get('load_average') or [])}.",
             f"Measured fp32 GEMM (2048^3): {report['gemm_gflops_per_s']:.0f} GFLOP/s "
             f"({report.get('gemm_gflop_per_cpu_s', float('nan')):.0f} GFLOP per CPU second); bf16 GEMM "
             f"{_bf16_peak_text(report.get('gemm_bf16_gflops_per_s'))}. One pair per call, median of "
             f"the repeats; CPU ms = process CPU time of a call (all threads); GFLOP = executed matmul/attention FLOPs; "
             f"of GEMM = achieved FLOP/s over the fp32 GEMM's, by wall time and by CPU time; of bf16 GEMM = over the bf16 one.", "",
             "| matcher | keypoints | median ms | CPU ms | matches | GFLOP | GFLOP/s | of GEMM | of GEMM (CPU) | of bf16 GEMM | peak RSS MB | forward peak MB |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    names = {"sam": "SAM (dtype auto)", "sam_fp32": "SAM (fp32)", "superglue": "SuperGlue-style ref.",
             "sam_ref": "SAM, reference path", "lightglue": "LightGlue-ALIKED (adaptive, pretrained)",
             "sam_onnx": "SAM on onnxruntime (fp32)", "sam_onnx_int8": "SAM on onnxruntime (int8 dynamic)",
             "lightglue_full": "LightGlue-ALIKED (full depth, pretrained)"}
    for r in report["rows"]:
        fl = (f"{r['gflop']:.1f} | {r['gflops_per_s']:.0f} | {100 * r['gemm_fraction']:.0f}% | "
              f"{100 * r.get('gemm_fraction_cpu', float('nan')):.0f}% | {_percent(r.get('gemm_bf16_fraction'))}"
              if "gflop" in r else "- | - | - | - | -")
        lines.append(f"| {names.get(r['matcher'], r['matcher'])} | {r['keypoints']} | {r['median_ms']:.0f} | "
                     f"{r.get('cpu_ms', float('nan')):.0f} | {r['matches']} | "
                     f"{fl} | {r['peak_rss_mb']:.0f} | {r['forward_peak_mb']:.0f} |")
    onnx_rows = [r for r in report["rows"] if "agreement_with_torch_fp32" in r]
    if onnx_rows:
        lines += ["", "SAM on onnxruntime against PyTorch fp32 on the same input: matches0 equal per keypoint "
                  "(SAM, fp32: the matches PyTorch fp32 finds).", "",
                  "| runtime | keypoints | median ms | matches | PyTorch fp32 matches | same matches0 |", "|---|---|---|---|---|---|"]
        for r in onnx_rows:
            lines.append(f"| {names.get(r['matcher'], r['matcher'])} | {r['keypoints']} | {r['median_ms']:.0f} | "
                         f"{r['matches']} | {r['torch_fp32_matches']} | {100 * r['agreement_with_torch_fp32']:.2f} % |")
        lg = {r["keypoints"]: r["median_ms"] for r in report["rows"] if r["matcher"] == "lightglue"}
        if lg:
            lines += ["", "Time over adaptive LightGlue's on the same keypoints (the goal of issue #46: <= 0.5):", "",
                      "| matcher | " + " | ".join(str(k) for k in sorted(lg)) + " |", "|---|" + "---|" * len(lg)]
            for m in dict.fromkeys(r["matcher"] for r in report["rows"] if r["matcher"].startswith("sam")):
                t = {r["keypoints"]: r["median_ms"] for r in report["rows"] if r["matcher"] == m}
                lines.append(f"| {names.get(m, m)} | " + " | ".join(f"{t[k] / lg[k]:.2f}" if k in t else "-" for k in sorted(lg)) + " |")
        for r in onnx_rows:
            if r.get("onnx_profile"):
                top = ", ".join(f"{p['op']} {p['ms']:.0f} ms ({100 * p['share']:.0f}%)" for p in r["onnx_profile"])
                lines.append(f"onnxruntime profile, {names.get(r['matcher'], r['matcher'])} at {r['keypoints']}: {top}.")
    sk = report.get("sinkhorn")
    if sk:
        lines += ["", "Sinkhorn alone, 100 iterations, scores with a trained matcher's spread "
                  f"({sk[0]['score_range'][0]:.0f} .. {sk[0]['score_range'][1]:.0f}; random-weight models score near 0):", "",
                  "| keypoints | log-space reference ms (CPU) | exp-domain ms (CPU) | max abs diff log P |", "|---|---|---|---|"]
        for r in sk:
            ref = f"{r['log_ms']:.0f} ({r['log_cpu_ms']:.0f})" if "log_ms" in r else "skipped"
            diff = f"{r['max_abs_diff']:.1e}" if "max_abs_diff" in r else "-"
            lines.append(f"| {r['keypoints']} | {ref} | {r['exp_ms']:.0f} ({r['exp_cpu_ms']:.0f}) | {diff} |")
    b = report.get("batching")
    if b:
        lines += ["", f"Batched SAM, {b['batch']} pairs at {b['keypoints']} keypoints: {b['batched_ms']:.0f} ms in one call "
                  f"({b['batched_pairs_per_s']:.2f} pairs/s) vs {b['sequential_ms']:.0f} ms for {b['batch']} sequential calls "
                  f"({b['sequential_pairs_per_s']:.2f} pairs/s): throughput x{b['throughput_ratio']:.2f} "
                  f"(CPU time {b.get('batched_cpu_ms', float('nan')):.0f} vs {b.get('sequential_cpu_ms', float('nan')):.0f} ms: "
                  f"x{b.get('cpu_ratio', float('nan')):.2f})"
                  f"{'' if b['same_matches'] else ' (MATCHES DIFFER)'}."]
    e = report.get("end_to_end")
    if e:
        stages = ", ".join(f"{k} {v:.0f}" for k, v in e["stages_ms"].items())
        lines += ["", f"End to end per pair ({e['images'][0]} / {e['images'][1]}, RootSIFT up to {e['max_keypoints']} "
                  f"keypoints, got {e['keypoints'][0]}/{e['keypoints'][1]}, {e['matches']} matches, {e['inliers']} inliers): "
                  f"{e['total_ms']:.0f} ms, CPU {e.get('cpu_ms', float('nan')):.0f} ms (wall ms per stage: {stages})."]
    return "\n".join(lines)


if __name__ == "__main__":  # worker: python -m sam.eval.bench '{"kind": ...}'
    print(RESULT_TAG + json.dumps(_worker(json.loads(sys.argv[1]))), flush=True)
