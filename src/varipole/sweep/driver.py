"""A whole sweep: chunks to a backend, finished chunks written as they come, then the results folder."""

from __future__ import annotations

import math
import sys
import time
from typing import Any, Callable

import numpy as np

from .._numbers import whole
from .._outdir import OutputFolder, check_signals
from .._progress import Progress
from . import backends
from .output import Partial, _pyarrow, versions, write_results
from .run import Plan
from .spec import Sweep

__all__ = ["run_sweep", "make_plan", "DEFAULT_CHUNK"]

#: Runs per chunk by default: about 0.4 GB of samples per chunk for a 20 s run at 100 samples/s.
DEFAULT_CHUNK = 1000


def make_plan(sweep: Sweep, *, save_every: int = 0) -> Plan:
    """The :class:`Plan` every worker gets."""
    from .spec import _plain

    columns = list(sweep.rows(0, 1))
    per_robot = ("run", "sensors.seed")  # a noise seed is given per robot (simulate's noise_seeds): runs still batch
    structure = tuple(c for c in columns if c not in per_robot and not c.startswith("initial.") and not c.endswith(".factor"))
    initial = tuple(c for c in columns if c.startswith("initial.") and not c.endswith(".factor"))
    return Plan(source=_plain(sweep.scenario.source), tolerance=sweep.tolerance, structure=structure,
                initial=initial, digest=sweep.digest, inputs=tuple(sweep.scenario.controller().input_names),
                save_every=save_every)  # fmt: skip


def run_sweep(
    sweep: Sweep,
    out: OutputFolder,
    *,
    chunk_size: int = DEFAULT_CHUNK,
    jobs: int | None = None,
    scheduler: str | None = None,
    local_cluster: int | None = None,
    resume: bool = False,
    save_every: int = 0,
    figures: bool = True,
    say: Callable[[str], None] | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Run ``sweep`` into the (entered) output folder ``out``; return its summary.

    Parameters
    ----------
    sweep : Sweep
    out : OutputFolder
        Already entered (checked and locked).
    chunk_size : int
        Runs per chunk (a task; a written file).
    jobs : int, optional
        Worker processes on this machine.
    scheduler : str, optional
        Address of a running Dask scheduler.
    local_cluster : int, optional
        Start a Dask ``LocalCluster`` of this many workers on 127.0.0.1.
    resume : bool
        Keep the chunks an interrupted run of this sweep wrote; run the rest.
    save_every : int
        Also keep every ``save_every``-th sample of each trajectory (0: none).
    figures : bool
        Draw the figures (:mod:`varipole.sweep.figures`).
    progress : bool
        Show a :class:`varipole._progress.Progress` bar on stderr (drawn only
        on a terminal and not under ``varipole --quiet``).
    """
    say = say or (lambda text: print(f"varipole: {text}", file=sys.stderr, flush=True))
    chunk_size = whole(chunk_size, "--chunk-size", minimum=1)
    count = sweep.count
    n_chunks = -(-count // chunk_size)
    _pyarrow()  # a missing pyarrow is said before anything runs
    plan = make_plan(sweep, save_every=save_every)
    partial = Partial(out.path, sweep.digest, chunk_size, count)
    skip = partial.open(resume=resume, restart=out.overwrite and not resume)
    if skip:
        say(f"resuming: {len(skip)} of {n_chunks} chunks already done")

    def bounds(i: int) -> tuple[int, int]:
        return i * chunk_size, min(count, (i + 1) * chunk_size)

    def tasks():
        for i in range(n_chunks):
            if i not in skip:
                check_signals()
                yield i, sweep.rows(*bounds(i))

    if local_cluster is not None or scheduler is not None:
        name = "dask"
        done = backends.dask_cluster(plan, tasks(), scheduler=scheduler, local=local_cluster, say=say)
    elif jobs is not None and jobs > 1:
        name = f"processes ({jobs})"
        done = backends.processes(plan, tasks(), jobs)
    else:
        name = "in-process"
        done = backends.in_process(plan, tasks())
    bar = Progress(count, label="sweep", done=sum(bounds(i)[1] - bounds(i)[0] for i in skip)) if progress else None
    start = time.perf_counter()
    try:
        for index, columns in done:
            rows = sweep.rows(*bounds(index))
            if not np.array_equal(rows["run"], columns["run"]):
                raise RuntimeError(f"chunk {index} came back with other runs")  # a bug, never the user's
            partial.write(index, {**rows, **{k: v for k, v in columns.items() if k != "run"}})
            check_signals()
            if bar is not None:
                bar.update(len(rows["run"]))
    except BaseException:
        if bar is not None:
            bar.close()
        if not partial.done():  # nothing finished: leave nothing behind
            partial.remove()
        raise
    wall = time.perf_counter() - start
    results = partial.read(n_chunks)
    summary = _summary(sweep, results, wall)
    info = {**versions(name), "chunk_size": chunk_size, "chunks": n_chunks, "wall_time_s": wall,
            "resumed_chunks": len(skip)}  # fmt: skip
    with out.replacing() as folder:
        write_results(folder, results, sweep, summary, info)
        if figures:
            from .figures import save_figures

            save_figures(folder / "figures", results, sweep)
    partial.remove()
    return summary


def _summary(sweep: Sweep, results, wall: float) -> dict[str, Any]:
    success = np.asarray(results.column("success").to_numpy(zero_copy_only=False), dtype=bool)
    failed = np.asarray(results.column("failed").to_numpy(zero_copy_only=False), dtype=bool)
    settle = results.column("settling_time").to_numpy(zero_copy_only=False)
    return {
        "base": sweep.base, "count": sweep.count, "runs": sweep.runs, "seed": sweep.seed,
        "grid_points": sweep.grid_size, "tolerance_m": sweep.tolerance,
        "axes": {a.key: {"kind": a.kind, "factor": a.factor, **({"values": list(a.values)} if a.grid else
                 {"params": list(a.params), "bounds": a.bounds})} for a in sweep.axes},
        "success_rate": float(success.mean()) if success.size else math.nan,
        "failed": int(failed.sum()),
        "median_settling_time_s": float(np.nanmedian(settle)) if np.isfinite(settle).any() else None,
        "wall_time_s": wall,
    }  # fmt: skip
