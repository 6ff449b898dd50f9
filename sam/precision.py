"""Which floating-point type the network runs in: bfloat16 where the hardware has fast bf16 matrix units
(CPUs with AMX-BF16 or AVX512-BF16, CUDA GPUs with bf16 support), float32 elsewhere. Optimal transport and
losses always run in float32; float32 is the reference everywhere."""
from __future__ import annotations

import functools
import os
from pathlib import Path

import torch

DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}
# What 'auto' resolves to when set (e.g. float32): the reference path on any machine, as CI runs it on bf16 machines
AUTO_DTYPE_ENV = "SAM_AUTO_DTYPE"


@functools.lru_cache(maxsize=None)
def cpu_has_fast_bf16() -> bool:
    """AMX-BF16 or AVX512-BF16 in /proc/cpuinfo and oneDNN's bf16 kernels in this torch build."""
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    if "amx_bf16" not in flags and "avx512_bf16" not in flags:
        return False
    try:
        return bool(torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


def autocast_dtype(setting: str | bool, device_type: str) -> torch.dtype:
    """The network's dtype for `setting` ('auto' | 'float32' | 'bfloat16' | 'float16', or a bool for bf16 on/off)
    on a device of type `device_type` ('cpu' | 'cuda' | ...). 'auto': bfloat16 where it is fast, else float32, unless
    $SAM_AUTO_DTYPE names a dtype."""
    if isinstance(setting, bool):
        setting = "bfloat16" if setting else "float32"
    if setting == "auto" and os.environ.get(AUTO_DTYPE_ENV):
        setting = os.environ[AUTO_DTYPE_ENV]
        if setting not in DTYPES:
            raise ValueError(f"${AUTO_DTYPE_ENV} must be one of {', '.join(DTYPES)}, not {setting!r}")
    if setting == "auto":
        if device_type == "cuda":
            fast = torch.cuda.is_available() and torch.cuda.is_bf16_supported()
        else:
            fast = device_type == "cpu" and cpu_has_fast_bf16()
        return torch.bfloat16 if fast else torch.float32
    if setting not in DTYPES:
        raise ValueError(f"dtype must be auto, {', '.join(DTYPES)}, not {setting!r}")
    return DTYPES[setting]
