"""The C backend: the built-in plants and laws compiled ahead of time (``varipole._ckernels``).

The extension is built when varipole is installed (it needs a C compiler; see
``setup.py``) from the kernels translated by :mod:`varipole._cgen`. It loads
in about a millisecond, where numba takes most of a second, so a single run
of a built-in pair is compiled from its first run on. :func:`rk4_runner`
has the runner contract of :mod:`varipole._engines`; :func:`one_robot_law`
returns what :func:`varipole._jit.one_robot_law` returns, faster.

:func:`load` answers None when the extension was not built (no compiler at
install), is stale or is switched off, and :func:`covers` says whether it
holds a pair; callers then fall back to numba or numpy.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import os
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from . import _backends
from ._errors import ScenarioError, VaripoleWarning
from ._memory import proc_bytes

__all__ = ["load", "holds_law", "covers", "rk4_runner", "hold_stepper", "commands", "one_robot_law", "threads",
           "set_threads", "reused_memory", "flat_reference"]

_MODULE: list[ModuleType | None] = []


def load() -> ModuleType | None:
    """The extension module, or None if it was not built, is stale or is switched off (``_backends.disabled("c")``).

    Stale: built from another ``_ckernels_gen.h`` than the one beside it (an
    edit of the kernels after the last build); it is then not used, with one
    warning, until the package is built again.
    """
    if not _MODULE:
        try:
            from . import _ckernels
        except ImportError:
            _ckernels = None  # type: ignore[assignment]
        else:
            if not _current(_ckernels):
                warnings.warn(STALE_WARNING, VaripoleWarning, stacklevel=2)
                _ckernels = None  # type: ignore[assignment]
            else:
                _backends.register("c", _ckernels)
        _MODULE.append(_ckernels)
    return None if _MODULE[0] is None else _backends.get("c")


STALE_WARNING = ("the C extension varipole._ckernels was built from other kernels than these (rebuild it: "
                 "pip install -e .); running on numba or numpy meanwhile")  # fmt: skip


def _current(ext: ModuleType) -> bool:
    """Whether ``ext`` was built from the header beside it (True when the header is not shipped)."""
    header = Path(__file__).with_name("_ckernels_gen.h")
    if not header.exists():
        return True
    text = header.read_text(encoding="utf-8")
    body = text[: text.rfind("\n#define KERNELS_DIGEST")] if "#define KERNELS_DIGEST" in text else text
    return hashlib.sha256(body.encode("utf-8")).hexdigest() == getattr(ext, "KERNELS_DIGEST", None)


@contextlib.contextmanager
def reused_memory() -> Iterator[None]:
    """Within: numpy's arrays take their buffers from a cache that their frees fill, for the same sizes again.

    For loops that make the same large temporaries again and again (the
    reference of each chunk of a run): freed at the top of the heap, the C
    library gives such memory back to the system, and the next chunk faults
    each page in again (about 100 page faults, 0.3 ms, per chunk of the
    paper's runs: 0 with the cache). The extension keeps up to 16 MiB of
    freed buffers of at least 16 KiB, the oldest given back first, for the
    arrays made within; only this thread's allocations go through it. Without
    the extension, nothing changes.
    """
    ext = load()
    if ext is None:
        yield
        return
    previous = ext.reuse_memory()
    try:
        yield
    finally:
        ext.restore_memory(previous)


def flat_reference(plan: tuple | None, t: np.ndarray, width: int) -> np.ndarray | None:
    """A flatness law's reference rows at ``t`` in one pass in C, or None.

    Parameters
    ----------
    plan : tuple or None
        The C programs of the rows, from the controller's ``_reference_plan``:
        ``(trajectory, poles_x, poles_y, n_poles, fused)`` as ``_ckernels.flat_reference``
        takes them; None: there is none.
    t : ndarray, shape (N,)
        Times, s.
    width : int
        Columns of a row.

    Returns
    -------
    ndarray, shape (N, width), or None
        What :meth:`varipole.controllers._FlatnessController.reference` computes, by the same
        operations (the expression tapes' and the synthesis's) on blocks of times that stay in
        cache, with no Python between. None without a plan, or where the synthesis flags a
        point (repeated eigenvalues, complex gains: numpy's path then names the error).
    """
    if plan is None:
        return None
    rows = np.empty((t.size, width))
    return None if load().flat_reference(*plan, np.ascontiguousarray(t, dtype=float), rows) else rows


def _key(fn: Callable) -> str:
    return f"{fn.__module__}.{fn.__name__}"


def holds_law(law: Callable) -> bool:
    """Whether the (loaded, current) extension holds the law kernel ``law``."""
    ext = load()
    return ext is not None and _key(law) in ext.LAWS


def covers(plant: Any, controller: Any) -> bool:
    """Whether the extension holds both kernels of this pair, and they fit each other."""
    ext = load()
    if ext is None or plant.kernel is None or controller.kernel is None:
        return False
    law, rhs = ext.LAWS.get(_key(controller.kernel)), ext.PLANTS.get(_key(plant.kernel))
    if law is None or rhs is None:
        return False
    _, _, _, law_y, law_c, law_u, law_cd = law
    _, _, rhs_y, rhs_u, ny = rhs
    return ny == plant.n_state and law_y <= ny and rhs_y <= ny and rhs_u <= law_u and law_c <= law_cd


#: Environment variable that sets the C loop's threads (default: the cores this process may run on).
THREADS_VARIABLE = "VARIPOLE_NUM_THREADS"
#: Robot-steps from which a loop runs on several threads (below, starting them costs more than they save).
THREADED_FROM = 200_000
_THREADS: list[int] = []


def threads() -> int:
    """Threads the C loop runs a big batch on: :func:`set_threads`'s, else ``$VARIPOLE_NUM_THREADS``, else the cores.

    Raises
    ------
    ScenarioError
        ``VARIPOLE_NUM_THREADS`` is not a whole number >= 1.
    """
    if _THREADS:
        return _THREADS[-1]
    text = os.environ.get(THREADS_VARIABLE, "").strip()
    if text:
        try:
            count = int(text)
        except ValueError:
            count = 0
        if count < 1:
            raise ScenarioError(THREADS_VARIABLE, f"must be a whole number >= 1; got {text!r}.")
        return count
    return _cpus()


def _cpus() -> int:
    """The CPUs this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def spare_cpu() -> bool:
    """Whether a CPU this process may run on is idle now, for a helper thread to take.

    Fewer threads runnable on the machine at this instant (the fourth field of
    /proc/loadavg, the caller included) than CPUs in this process's affinity.
    On a loaded machine (a test suite, a sweep's worker processes on every
    core), a second thread would only take its time from the first: one
    thread then does the same work with less CPU. True where the count cannot
    be read (not Linux).
    """
    try:
        running = int(proc_bytes("/proc/loadavg").split()[3].split(b"/")[0])
    except (OSError, ValueError, IndexError):
        return True
    return running < _cpus()


def set_threads(count: int | None) -> None:
    """Run the C loop on ``count`` threads from now on in this process (None: back to :func:`threads`' default)."""
    _THREADS.clear()
    if count is not None:
        if isinstance(count, bool) or not isinstance(count, int) or count < 1:
            raise ScenarioError("threads", f"must be a whole number >= 1; got {count!r}.")
        _THREADS.append(count)


def hold_stepper(plant: Any) -> Callable[[np.ndarray, np.ndarray, float, int], None] | None:
    """``step(y, u, h, n)``: ``n`` RK4 steps of ``h`` of ``plant`` under the held ``u``, ``y`` in place, in C.

    :func:`varipole._rk4.rk4_step` operation for operation (the sampled loop's plant step), each robot on
    its own: ``y`` C-contiguous float64 ``(..., n_state)``, ``u`` ``(..., n_input)`` (a row per robot, or
    one for all). None if the extension is not loaded or does not hold the plant's kernel.
    """
    ext = load()
    rhs = None if ext is None or plant.kernel is None else ext.PLANTS.get(_key(plant.kernel))
    if rhs is None or rhs[4] != plant.n_state:
        return None
    index, hold = rhs[0], ext.hold
    pp = np.ascontiguousarray(plant.kernel_params, dtype=float)

    def step(y: np.ndarray, u: np.ndarray, h: float, n: int) -> None:
        hold(index, pp, y, u, h, n)

    return step


def rk4_runner(plant: Any, controller: Any, shape: tuple[int, ...]) -> Callable:
    """``run(ref, s0, h, n, stride, out) -> (s, bad)``: RK4 of the pair in C, releasing the GIL.

    ``s0`` has shape ``(..., ns)`` (``shape``); ``out`` the rows ``(n // stride, ..., ns)``;
    ``bad`` is the first step after which a sampled state was not finite, or -1. A batch
    of at least :data:`THREADED_FROM` robot-steps runs on :func:`threads` threads; each
    robot's arithmetic is the same whatever the threads and the batch around it.
    """
    ext = load()
    law, rhs = ext.LAWS[_key(controller.kernel)], ext.PLANTS[_key(plant.kernel)]
    if shape[-1] != plant.n_state + law[6]:
        raise ScenarioError("c0", f"{controller.kernel.__name__} has {law[6]} internal states; the state given has "
                                  f"{shape[-1] - plant.n_state}")  # fmt: skip
    pc = np.ascontiguousarray(controller.kernel_params, dtype=float)
    pp = np.ascontiguousarray(plant.kernel_params, dtype=float)

    robots = math.prod(shape[:-1])

    def run(ref, s0, h, n, stride, out):
        s = np.array(s0, dtype=float, order="C")
        ref = np.ascontiguousarray(ref, dtype=float)
        count = threads() if robots * n >= THREADED_FROM else 1
        bad = _into(out, lambda rows: ext.rk4(law[0], rhs[0], pc, pp, ref, s, float(h), int(n), int(stride), rows,
                                              int(ref.shape[-1]), count))  # fmt: skip
        return s, bad

    def flat(plan, s0, t0, h, n, stride, out, first, chunk, stop_on_bad, samples=None):
        """``(s, bad, done, ref, law)``: ``run``'s RK4 with the reference of ``plan`` computed in C beside the
        integration (on a second thread where :func:`threads` allows more than one and :func:`spare_cpu` finds
        one idle).

        ``bad`` is the run's first non-finite step (or -1), ``done`` the steps integrated (fewer than ``n``
        where a chunk's synthesis was flagged, or, with ``stop_on_bad``, after the chunk that went bad);
        ``ref`` the reference rows at the times ``samples`` (shape ``(T,)``), computed once the chunks'
        were, or None (no ``samples``, a run that ended early, a flagged synthesis); ``law`` the law's
        commands and rates there, ``(u, c_dot)`` of shapes ``(T, ..., n_input)`` and ``(T, ..., n_state)``,
        as :func:`commands` computes them at the initial state and the rows of ``out``, made behind the
        integration, or None where ``ref`` is. None for a batch big enough to integrate on several threads.
        """
        if (robots * chunk >= THREADED_FROM and threads() > 1) or plan[0][3].size + 2 * plan[3] != law[2]:
            return None  # many threads' work; a law that reads other rows than the plan's
        s = np.array(s0, dtype=float, order="C")
        times = None if samples is None else np.ascontiguousarray(samples, dtype=float)
        ref = u = c_dot = None
        if times is not None:  # the reference, the commands and the rates at the samples
            ref = np.empty((times.size, law[2]))
            u, c_dot = (np.empty((times.size,) + s.shape[:-1] + (size,)) for size in (law[5], law[6]))
        helper = threads() > 1 and spare_cpu()  # a second thread only where it would not take the first one's CPU
        bad, done, made, commanded = _into(out, lambda rows: ext.rk4_flat(
            law[0], rhs[0], pc, pp, s, float(h), int(n), int(stride), rows, float(t0), int(first), int(chunk),
            bool(stop_on_bad), *plan, times, ref, helper, u, c_dot))  # fmt: skip
        return s, bad, done, ref if made else None, (u, c_dot) if commanded else None

    run.releases_gil = True  # type: ignore[attr-defined]
    run.flat = flat  # type: ignore[attr-defined]
    return run


def _into(out: np.ndarray, fill: Callable[[np.ndarray], Any]) -> Any:
    """``fill(rows)`` with ``rows`` C-contiguous: ``out`` itself, else a buffer copied into ``out`` after."""
    rows = out if out.flags.c_contiguous else np.empty(out.shape)
    got = fill(rows)
    if rows is not out:
        out[...] = rows
    return got


def commands(controller: Any, ref: np.ndarray, states: np.ndarray, ny: int, *, rates: bool = False) -> Any:
    """The law's commands at sampled states, in C: shape ``(T, ..., n_input)``; with ``rates``, also ``c'``.

    Parameters
    ----------
    controller : Controller
        One whose law kernel the extension holds (:func:`holds_law`).
    ref : ndarray, shape (T, width)
        The reference rows at the samples' times.
    states : ndarray, shape (T, ..., ns)
        The samples of the RK4 loop: the plant's ``ny`` states, then the law's.
    ny : int
    rates : bool
        Return ``(u, c_dot)``, the law's internal rates too (shape ``(T, ..., n_state)``).

    The values are those the loop's first stage computes at a step's start
    (the heading's cosine and sine from C's ``cos`` and ``sin``).
    """
    ext = load()
    law = ext.LAWS[_key(controller.kernel)]
    ref = np.ascontiguousarray(ref, dtype=float)
    s = np.ascontiguousarray(states, dtype=float)
    u = np.empty(s.shape[:-1] + (law[5],))
    pc = np.ascontiguousarray(controller.kernel_params, dtype=float)
    count = threads() if s.size >= THREADED_FROM else 1
    c_dot = np.empty(s.shape[:-1] + (law[6],)) if rates else None
    ext.commands(law[0], pc, ref, s, u, int(ref.shape[-1]), int(ny), count, c_dot)
    return (u, c_dot) if rates else u


def one_robot_law(law: Callable, params: np.ndarray, sizes: tuple[int, int, int]) -> Callable:
    """``f(r, y, c) -> u + c'`` for one robot in C, with the contract of :func:`varipole._jit.one_robot_law`.

    ``r``, ``y`` and ``c`` must be 1-D contiguous float64 arrays (others raise
    ``TypeError``) of exactly the ``sizes`` (others raise ``ValueError``).
    """
    ext = load()
    index, _, n_r, n_y, n_c, _, n_cd = ext.LAWS[_key(law)]
    n_ref, ny, nc = sizes
    if n_ref < n_r or ny < max(n_y, 3) or nc != n_cd:
        raise ScenarioError("", f"the compiled {law.__name__} takes a reference row, a plant state and an internal "
                                f"state of sizes {n_r}, {max(n_y, 3)} and {n_cd}")  # fmt: skip
    return ext.bind(index, n_ref, ny, nc, np.array(params, dtype=float, order="C"))  # a private copy of the parameters
