"""One line saying which machine a benchmark ran on: every script prints it first.

The figures depend on the CPU: on Intel with AVX-512, numpy's float64 ``exp``,
``log``, ``tan`` and ``pow`` are its own SIMD kernels, which the compiled
expression tape does not reproduce bit for bit, so trees using them are
evaluated by numpy there (correct, slower); on AMD EPYC they are the C
library's and the tape takes them. The line names the CPU, its widest SIMD
extension and the kernels the tape reproduces here.
"""

from __future__ import annotations

import os
import platform
import statistics
import time

import numpy as np


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux, else :func:`platform.processor`)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def simd() -> str:
    """numpy's widest SIMD extension found on this CPU (e.g. ``X86_V4`` = AVX-512)."""
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as features
    except ImportError:  # numpy < 2
        from numpy.core._multiarray_umath import __cpu_features__ as features
    if features.get("AVX512F"):
        return "AVX-512"
    if features.get("AVX2"):
        return "AVX2"
    return "baseline SIMD"


def tape_kernels() -> str:
    """The interpreter of the expression tapes here and the float64 kernels it reproduces."""
    from varipole.expressions import _tape

    if _tape.vm_kind() is None:
        try:
            import varipole._jit  # noqa: F401  (numba's interpreter, where the C one was not built)
        except ImportError:
            return "no tape interpreter"
    real = sorted(_tape.reproduced(np.float64))
    missing = sorted(set(_tape._CHECKED) - set(real))
    return (f"{_tape.vm_kind()} tape reproduces {', '.join(real)}"
            + (f"; numpy keeps {', '.join(missing)}" if missing else ""))  # fmt: skip


def describe() -> str:
    """The machine line printed at the top of every benchmark."""
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (f"machine: {cpu_model()} ({simd()}), {platform.machine()}, {os.cpu_count()} cores, load {load:.1f}; "
            f"Python {platform.python_version()}, numpy {np.__version__}; {tape_kernels()}")  # fmt: skip


def median_time(fn, repeats: int, *, warm_up: bool = False) -> tuple[float, object]:
    """``(median wall time of fn() in s over repeats, the last result)``; ``warm_up``: one untimed call first.

    The one timing helper of the benchmarks (a numba compile or a cache load belongs in the warm-up).
    """
    if warm_up:
        fn()
    times, out = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), out
