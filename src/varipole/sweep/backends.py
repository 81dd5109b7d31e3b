"""Where the chunks run: in this process (default), in worker processes, or on a Dask cluster.

Every backend runs the same :func:`varipole.sweep.run.run_chunk` on the same
rows, so results are identical bit for bit whatever the backend; chunks are
yielded as they finish (in any order), with at most ``window`` in flight, so
memory stays bounded however many runs the sweep holds.
"""

from __future__ import annotations

import os
import sys
from typing import Callable, Iterable, Iterator

import numpy as np

from .._errors import MissingDependency, SimulationError
from .run import Plan, run_chunk

__all__ = ["in_process", "processes", "dask_cluster"]

#: Seconds to wait for a scheduler given by address.
CONNECT_TIMEOUT = 10

Task = tuple[int, dict]  # (chunk index, rows)
Done = Iterator[tuple[int, dict[str, np.ndarray]]]


def in_process(plan: Plan, tasks: Iterable[Task]) -> Done:
    """One chunk after another, here (the C loop runs a chunk on every core)."""
    for index, rows in tasks:
        yield index, run_chunk(plan, rows)


#: A worker's environment: one thread for the compiled loops (the workers already fill the cores).
ONE_THREAD = {"NUMBA_NUM_THREADS": "1", "VARIPOLE_NUM_THREADS": "1"}


def _one_thread() -> None:
    """In a worker: one thread for the C loop and numba's (the workers already fill the cores)."""
    os.environ.update(ONE_THREAD)
    if "numba" in sys.modules:
        sys.modules["numba"].set_num_threads(1)


def _sliding(submit: Callable[[Task], object], wait_one: Callable[[], tuple], tasks: Iterable[Task],
             window: int) -> Done:  # fmt: skip
    """Keep ``window`` tasks in flight; yield each result as it comes."""
    it = iter(tasks)
    flying = 0
    for task in it:
        submit(task)
        flying += 1
        if flying >= window:
            break
    while flying:
        yield wait_one()
        flying -= 1
        for task in it:
            submit(task)
            flying += 1
            break


def processes(plan: Plan, tasks: Iterable[Task], jobs: int) -> Done:
    """``jobs`` worker processes on this machine, one thread for the compiled loop each.

    Started by a fork server where there is one (else spawned), never
    forked from this process: a process whose numba threads have run cannot
    fork safely (a forked child may hang).
    """
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    method = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context(method),
                               initializer=_one_thread)  # fmt: skip
    pending: dict = {}

    def submit(task: Task) -> None:
        pending[pool.submit(run_chunk, plan, task[1])] = task[0]

    def wait_one() -> tuple:
        done, _ = wait(pending, return_when=FIRST_COMPLETED)
        future = next(iter(done))
        return pending.pop(future), future.result()

    try:
        yield from _sliding(submit, wait_one, tasks, 2 * jobs)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def dask_cluster(plan: Plan, tasks: Iterable[Task], *, scheduler: str | None = None, local: int | None = None,
                 say: Callable[[str], None] = print) -> Done:  # fmt: skip
    """Chunks as Dask tasks on a running scheduler (``scheduler``) or a new ``LocalCluster`` of ``local`` workers.

    The local cluster listens on 127.0.0.1 only: ``local`` single-threaded
    worker processes (one thread for the compiled loop each). A worker that dies loses only
    its chunks in flight; the scheduler runs them again elsewhere.
    """
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise MissingDependency("--scheduler / --local-cluster", "distributed", "dask") from None
    cluster = None
    if local is not None:
        cluster = LocalCluster(n_workers=local, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address="127.0.0.1:0", env=ONE_THREAD)  # fmt: skip
        client = Client(cluster)
    else:
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError, ValueError) as exc:
            raise SimulationError(f"`--scheduler`: cannot reach a Dask scheduler at {scheduler!r}: {exc}") from None
    try:
        say(f"dask: {len(client.scheduler_info().get('workers', {}))} workers; dashboard {client.dashboard_link}")
        plan_future = client.scatter(plan, broadcast=True)
        queue = as_completed()
        chunk_of: dict = {}

        def submit(task: Task) -> None:
            future = client.submit(run_chunk, plan_future, task[1], key=f"varipole-sweep-{plan.digest[:12]}-{task[0]}",
                                   retries=3, pure=False)  # fmt: skip
            chunk_of[future.key] = task[0]
            queue.add(future)

        def wait_one() -> tuple:
            future = next(queue)
            result = future.result()
            index = chunk_of.pop(future.key)
            future.release()
            return index, result

        window = max(2, 2 * max(1, len(client.scheduler_info().get("workers", {}))))
        yield from _sliding(submit, wait_one, tasks, window)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
