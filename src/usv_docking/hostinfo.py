"""The host a benchmark ran on, for its JSON: CPU model, core count and the flags that pick the
inference path (no ROS, no torch)."""

from __future__ import annotations

import os
import platform
from typing import Any, Dict

#: The CPU flags that change how fast the NDPE runs: AVX2 (fp32 kernels), AVX-512, and the native
#: bfloat16 of AVX512-BF16 / AMX, which ``precision="auto"`` uses when it is there.
INFERENCE_FLAGS = ("avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile")


def machine_description() -> Dict[str, Any]:
    """``cpu_model``, ``cpu_flags`` (those of :data:`INFERENCE_FLAGS` present), ``native_bf16``,
    ``cpus``, ``python``, ``platform``.

    Figures from hosts with and without native bfloat16 differ several-fold for VGG-19, and the
    machines these benchmarks run on change between sessions: compare only like with like.
    """
    model, flags = None, set()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if model is None and line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                elif line.startswith("flags") and not flags:
                    flags = set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return {"cpu_model": model or platform.processor() or None,
            "cpu_flags": [f for f in INFERENCE_FLAGS if f in flags],
            "native_bf16": bool({"avx512_bf16", "amx_bf16"} & flags),
            "cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform()}
