"""Sweeps: Monte-Carlo and parameter studies of a scenario, from one process to a Dask cluster.

* :mod:`~varipole.sweep.spec`: the sweep file (axes, seeded draws);
* :mod:`~varipole.sweep.run`: one chunk of runs, in batch calls of :func:`varipole.simulate`;
* :mod:`~varipole.sweep.metrics`: the per-run metrics, reduced in the worker;
* :mod:`~varipole.sweep.backends`: in-process, worker processes, Dask;
* :mod:`~varipole.sweep.output`: chunk files, ``--resume``, the results folder;
* :mod:`~varipole.sweep.figures`: heat maps and distributions (matplotlib).

pyarrow (results) and dask.distributed (clusters) are optional: ``pip install 'varipole[sweep]'``.
"""

from .driver import run_sweep
from .output import read_results
from .spec import Axis, Sweep, load_sweep, sweep_from_dict

__all__ = ["Axis", "Sweep", "load_sweep", "sweep_from_dict", "run_sweep", "read_results"]
