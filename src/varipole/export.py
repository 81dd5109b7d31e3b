"""Run outputs that other tools can read: a CSV time series and a JSON summary.

:func:`write_run` writes a whole output folder atomically: everything goes to
a temporary sibling folder first, which replaces the target only when every
file is complete, so a failed run leaves nothing half-written. Only a folder
varipole wrote itself (it holds a manifest, ``.varipole-output.json``) is
replaced; the rules are in :mod:`varipole._outdir`.
"""

from __future__ import annotations

import json
import math
import os
import platform
from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

import numpy as np

from . import __version__
from ._errors import ScenarioError
from ._outdir import OutputFolder
from .registry import MODELS
from .scenarios import Scenario
from .simulation import SimulationResult

__all__ = ["COLUMNS", "columns", "trajectory_table", "summary", "stability", "write_csv", "write_run", "atomic_folder", "json_ready"]

#: Columns of ``trajectory.csv`` shared by both models, then per model.
COLUMNS = {
    "common": ("t", "x", "y", "theta", "v", "omega", "x_d", "y_d", "e1", "e2"),
    **{name: model.law_columns for name, model in MODELS.items()},
}


def columns(model: str) -> tuple[str, ...]:
    """The ``trajectory.csv`` header for a model."""
    return COLUMNS["common"] + COLUMNS[model]


def trajectory_table(result: SimulationResult, model: str) -> np.ndarray:
    """The time series as a ``(T, n_columns)`` array in :func:`columns` order (one robot)."""
    cols = columns(model)
    data = [result.t] + [np.asarray(result.signals[c]) for c in cols[1:]]
    if any(np.ndim(d) != 1 for d in data):
        raise ScenarioError("result", "trajectory_table takes the result of one robot (no batch axis).")
    return np.stack(data, axis=-1)


def write_csv(path: Path, header: tuple[str, ...], table: np.ndarray) -> None:
    """Write a numeric table with a header line; full double precision."""
    np.savetxt(path, table, delimiter=",", header=",".join(header), comments="", fmt="%.17g")


def _number(x: Any) -> Any:
    x = float(x)
    return x if np.isfinite(x) else None


def stability(scenario: Scenario) -> dict[str, dict[str, Any]]:
    """The stability check of each axis's PD-eigenvalues over the run, ``[0, duration]``, as JSON-ready data.

    :func:`varipole.spectral.check_stability` of ``poles.x`` and ``poles.y``
    (of the nominal schedule for limit-aware poles), once when both axes
    share their poles.

    Returns
    -------
    dict
        Per axis ``"x"``, ``"y"``: ``stable`` (bool), the conditions
        ``polynomial_order``, ``negative_mean``, ``distinct`` (bools), the
        numbers behind them and the one-line ``verdict``.
    """
    from .spectral import check_stability

    reports: dict[int, Any] = {}
    out = {}
    for axis, poles in (("x", scenario.poles_x), ("y", scenario.poles_y)):
        schedule = getattr(poles, "nominal", poles)  # limit-aware poles: the schedule they scale
        if id(schedule) not in reports:
            reports[id(schedule)] = check_stability(schedule, 0.0, scenario.duration)
        r = reports[id(schedule)]
        out[axis] = {
            "stable": r.stable,
            "horizon_s": [r.t0, r.t1],
            "polynomial_order": r.polynomial_order,
            "negative_mean": r.negative_mean,
            "distinct": r.distinct,
            "growth_exponent": [_number(v) for v in r.growth_exponent],
            "extended_mean": [_number(v) for v in r.extended_mean],
            "worst_window_mean": [_number(v) for v in r.worst_window_mean],
            "window_s": r.window,
            "min_separation": _number(r.min_separation),
            "verdict": r.verdict(),
        }
    return out


def summary(scenario: Scenario, result: SimulationResult, *, backend: str | None = None) -> dict[str, Any]:
    """Metrics, parameters and provenance of a run, as JSON-ready data.

    Errors are distances ``|(e1, e2)|`` in metres; "after settling" uses the
    samples ``t >= scenario.settle_time``.
    """
    err = result.position_error
    settle = scenario.settle_time
    metrics = {
        "max_error": _number(result.max_error()),
        "rms_error": _number(result.rms_error()),
        "settle_time": settle,
        "max_error_after_settle": _number(result.max_error(after=settle)),
        "rms_error_after_settle": _number(result.rms_error(after=settle)),
        "max_abs_e1": _number(np.abs(err[..., 0]).max()),
        "max_abs_e2": _number(np.abs(err[..., 1]).max()),
        "final_error": {"e1": _number(err[-1, 0]), "e2": _number(err[-1, 1])},
        "error_at": [
            {"t": t, "e1": _number(e[0]), "e2": _number(e[1])}
            for t, e in zip(scenario.report_times, result.error_at(scenario.report_times))
        ],
        "peaks": {k: _number(v) for k, v in result.peaks().items()},
    }
    info = result.info
    if info.get("sampled"):
        metrics["saturated_fraction"] = _number(info["saturated_fraction"])
        metrics["peak_limit_ratio"] = _number(info["peak_limit_ratio"])
    out = {
        "scenario": scenario.name,
        "description": scenario.description,
        "model": scenario.model,
        "metrics": metrics,
        "stability": stability(scenario),
        "parameters": {
            "duration": scenario.duration,
            "dt": scenario.dt,
            "sample_dt": scenario.sample_dt,
            "initial": dict(scenario.initial),
            "robot": asdict(scenario.robot),
            "plant_robot": asdict(scenario.plant_robot),
            "plant": scenario.plant_kind,
            "control": asdict(scenario.control),
            "sensors": asdict(scenario.sensors),
            "limits": asdict(scenario.limits),
            "scenario_table": json_ready(scenario.source),
        },
        "run": {
            "method": result.method,
            "backend": result.info.get("backend"),  # the engine that ran
            "backend_requested": backend,
            "n_rhs": result.n_rhs,
            "wall_time_s": result.wall_time,
            "samples": int(result.t.size),
            "seed": result.info.get("seed"),
            "sampled": bool(result.info.get("sampled", False)),
            "control_period_s": result.info.get("control_period"),
        },
        "versions": {
            "varipole": __version__,
            "numpy": np.__version__,
            "python": platform.python_version(),
        },
    }
    timing = getattr(scenario.trajectory, "info", None)
    if timing:  # a path's limit-aware timing and its check, a plan's samples
        out["trajectory"] = json_ready(dict(timing))
    return out


def json_ready(obj: Any) -> Any:
    """JSON-ready: mappings and sequences recursively, non-finite floats as strings."""
    if isinstance(obj, Mapping):
        return {str(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    return obj


def write_run(
    out_dir: str | os.PathLike[str] | OutputFolder,
    scenario: Scenario,
    result: SimulationResult,
    *,
    backend: str | None = None,
    figures: Callable[[Path], None] | None = None,
    overwrite: bool = False,
) -> dict[str, Any]:
    """Write ``trajectory.csv``, ``summary.json`` and optionally ``figures/``, atomically.

    Parameters
    ----------
    out_dir : path-like or OutputFolder
        Replaced as a whole if it exists and varipole wrote it (or ``overwrite``).
    figures : callable, optional
        Called with the (temporary) figures folder to fill it.
    overwrite : bool
        Replace a non-empty folder varipole did not write, or changed since.

    Returns
    -------
    dict
        The summary written.

    Raises
    ------
    OutputError
        If ``out_dir`` is refused (see :mod:`varipole._outdir`); nothing is written then.
    """
    with atomic_folder(out_dir, overwrite=overwrite) as tmp:
        write_csv(tmp / "trajectory.csv", columns(scenario.model), trajectory_table(result, scenario.model))
        data = summary(scenario, result, backend=backend)
        (tmp / "summary.json").write_text(json.dumps(data, indent=2, ensure_ascii=False) + "\n", encoding="utf-8")
        if figures is not None:
            (tmp / "figures").mkdir()
            figures(tmp / "figures")
    return data


@contextmanager
def atomic_folder(out_dir: str | os.PathLike[str] | OutputFolder, *, overwrite: bool = False) -> Iterator[Path]:
    """A temporary sibling folder to fill; it replaces ``out_dir`` whole if the block succeeds.

    ``out_dir`` is checked and locked first (unless it is an
    :class:`~varipole._outdir.OutputFolder` its caller holds already); a
    manifest of the files is added before the swap. On any exception the
    temporary folder is removed and ``out_dir`` is left as it was, so a failed
    run leaves nothing half-written.
    """
    if isinstance(out_dir, OutputFolder):
        with out_dir.replacing() as tmp:
            yield tmp
    else:
        with OutputFolder(out_dir, overwrite=overwrite) as folder, folder.replacing() as tmp:
            yield tmp
