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
from ._settle import SETTLE_TOLERANCE, settle_time
from ._units import column_docs, summary_units
from .registry import MODELS
from .scenarios import Scenario
from .simulation import SimulationResult
from .spectral import gains

__all__ = ["COLUMNS", "columns", "trajectory_table", "run_table", "desired_heading_speed", "summary", "stability",
           "versions", "loaded_versions", "write_csv", "write_run", "atomic_folder", "json_ready"]

#: The signal columns of ``trajectory.csv`` shared by both models, then per model (see :func:`run_table`).
COLUMNS = {
    "common": ("t", "x", "y", "theta", "v", "omega", "x_d", "y_d", "e1", "e2"),
    **{name: model.law_columns for name, model in MODELS.items()},
}
#: Columns computed from the trajectory and the errors, after the common ones.
DERIVED = ("e", "theta_d", "v_d")
#: Below this desired speed the desired point rests and ``theta_d`` is held, m/s.
REST_SPEED = 1e-9


def columns(model: str) -> tuple[str, ...]:
    """The signal columns of ``trajectory.csv`` for a model (the start of :func:`run_table`'s header)."""
    return COLUMNS["common"] + COLUMNS[model]


def trajectory_table(result: SimulationResult, model: str) -> np.ndarray:
    """The signals of :func:`columns` as a ``(T, n_columns)`` array (one robot)."""
    cols = columns(model)
    data = [result.t] + [np.asarray(result.signals[c]) for c in cols[1:]]
    if any(np.ndim(d) != 1 for d in data):
        raise ScenarioError("result", "trajectory_table takes the result of one robot (no batch axis).")
    return np.stack(data, axis=-1)


def run_table(scenario: Scenario, result: SimulationResult) -> tuple[tuple[str, ...], np.ndarray]:
    """``(header, table)`` of a run's ``trajectory.csv``, table shape ``(T, len(header))``.

    The columns: the signals of :func:`columns`; ``e = hypot(e1, e2)``; the
    desired heading ``theta_d`` and speed ``v_d`` from the trajectory's first
    derivative; the law's own columns; the gains ``alpha_x1 ... alpha_xn``,
    ``alpha_y1 ... alpha_yn`` of each axis's PD-eigenvalues at ``t`` (of the
    nominal schedule for limit-aware poles, named ``..._nominal``); then
    every further signal of the run, in its order (sampled runs'
    ``limit_ratio``, limit-aware poles' ``pole_scale``, the MuJoCo body's
    wheel speeds, slips and caster load). Units and meanings:
    :func:`varipole._units.column_docs`, also written into ``summary.json``.
    """
    base = trajectory_table(result, scenario.model)
    common = len(COLUMNS["common"])
    t = result.t
    e = np.hypot(result.signals["e1"], result.signals["e2"])
    theta_d, v_d = desired_heading_speed(scenario.trajectory, t)
    n = scenario.order
    gain_cols, gain_data = [], []
    for axis, poles in (("x", scenario.poles_x), ("y", scenario.poles_y)):
        nominal = getattr(poles, "nominal", None)
        alpha = gains(nominal if nominal is not None else poles, t, field=f"poles.{axis}")  # (T, n)
        gain_cols += [f"alpha_{axis}{j}" + ("_nominal" if nominal is not None else "") for j in range(1, n + 1)]
        gain_data.append(alpha)
    header = (*COLUMNS["common"], *DERIVED, *COLUMNS[scenario.model], *gain_cols)
    extra = [k for k in result.signals if k not in header]
    header += tuple(extra)
    table = np.column_stack([base[:, :common], e, theta_d, v_d, base[:, common:], *gain_data,
                             *(np.asarray(result.signals[k]) for k in extra)])  # fmt: skip
    return header, table


def desired_heading_speed(trajectory: Any, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(theta_d, v_d)``, shape ``(T,)`` each: the direction (rad, unwrapped) and speed (m/s) of ``z_d'(t)``.

    Where the desired point rests (``v_d <`` :data:`REST_SPEED`) the
    direction is that of the last moving sample (of the first one before
    it starts moving; 0 if it never moves).
    """
    d = np.asarray(trajectory(t, order=1), dtype=float)
    v_d = np.hypot(d[:, 0], d[:, 1])
    moving = v_d >= REST_SPEED
    if not moving.any():
        return np.zeros_like(v_d), v_d
    heading = np.arctan2(d[:, 1], d[:, 0])
    held = np.maximum.accumulate(np.where(moving, np.arange(t.size), -1))
    held[held < 0] = int(np.argmax(moving))
    return np.unwrap(heading[held]), v_d


def write_csv(path: Path, header: tuple[str, ...], table: np.ndarray) -> None:
    """Write a numeric table with a header line; full double precision (``%.17g``, as ``np.savetxt`` would).

    Rows are formatted from Python floats (``tolist``), one ``%`` per row: the
    same bytes as ``np.savetxt(..., fmt="%.17g")`` in about half its time, and
    a third less than ``repr`` of each number (measured on the 2-core Intel
    machine, 2001 x 24 values: 76 ms against 110 ms).
    """
    row = ",".join(["%.17g"] * len(header))
    lines = [",".join(header)] + [row % tuple(r) for r in np.asarray(table, dtype=float).tolist()]
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write("\n".join(lines) + "\n")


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


def summary(
    scenario: Scenario, result: SimulationResult, *, backend: str | None = None, header: tuple[str, ...] | None = None
) -> dict[str, Any]:
    """Metrics, parameters and provenance of a run, as JSON-ready data.

    Errors are distances ``e = |(e1, e2)|`` in metres. ``metrics``:
    ``settling_time``, the first sample time after which ``e`` stays below
    ``settle_tolerance`` (:func:`varipole._settle.settle_time`, as
    ``varipole compare`` measures it; ``null`` and ``settled = false`` if it
    never does); ``*_after_window`` over the samples ``t >=
    after_window_start`` (the scenario's ``[metrics] settle_time``, a fixed
    time, not a measurement). ``units`` gives the unit of every number by
    its dotted path, ``columns`` the unit and meaning of every
    ``trajectory.csv`` column (``header``, default :func:`run_table`'s).
    """
    err = result.position_error
    e = np.hypot(err[..., 0], err[..., 1])
    window = scenario.settle_time
    settling = settle_time(result.t, e, SETTLE_TOLERANCE)
    metrics = {
        "max_error": _number(result.max_error()),
        "rms_error": _number(result.rms_error()),
        "settling_time": _number(settling),
        "settled": bool(math.isfinite(settling)),
        "settle_tolerance": SETTLE_TOLERANCE,
        "after_window_start": window,
        "max_error_after_window": _number(result.max_error(after=window)),
        "rms_error_after_window": _number(result.rms_error(after=window)),
        "max_abs_e1": _number(np.abs(err[..., 0]).max()),
        "max_abs_e2": _number(np.abs(err[..., 1]).max()),
        "final_error": {"e1": _number(err[-1, 0]), "e2": _number(err[-1, 1]), "e": _number(e[-1])},
        "error_at": [
            {"t": t, "e1": _number(v[0]), "e2": _number(v[1]), "e": _number(np.hypot(v[0], v[1]))}
            for t, v in zip(scenario.report_times, result.error_at(scenario.report_times))
        ],
        "peaks": {k: _number(v) for k, v in result.peaks().items()},
    }
    info = result.info
    if info.get("sampled"):
        metrics["saturated_fraction"] = _number(info["saturated_fraction"])
        metrics["peak_limit_ratio"] = _number(info["peak_limit_ratio"])
    checks = stability(scenario)
    if header is None:
        header = run_table(scenario, result)[0]
    nominal = any(hasattr(p, "nominal") for p in (scenario.poles_x, scenario.poles_y))
    out = {
        "scenario": scenario.name,
        "description": scenario.description,
        "model": scenario.model,
        "metrics": metrics,
        "stable": all(r["stable"] for r in checks.values()),
        "stability": checks,
        "parameters": {
            "duration": scenario.duration,
            "dt": scenario.dt,
            "sample_dt": scenario.sample_dt,
            "trajectory": _trajectory(scenario),
            "poles": _poles(scenario),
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
            "method": result.method,  # what integrated: rk4, dop853, or the physics engine (mujoco)
            "backend": info.get("backend"),  # the engine that ran
            "backend_requested": backend,
            "n_rhs": result.n_rhs,
            "wall_time_s": result.wall_time,
            "samples": int(result.t.size),
            "seed": info.get("seed"),
            "noise": scenario.sensors.active,
            "sampled": bool(info.get("sampled", False)),
            "control_period_s": info.get("control_period"),
            "hold": info.get("hold"),  # what the sampled law held: "sample" or "midpoint" (None: continuous)
        },
        "versions": versions(result),
        "units": summary_units(metrics["peaks"]),
        "columns": column_docs(tuple(header), scenario.order, nominal=nominal),
    }
    timing = getattr(scenario.trajectory, "info", None)
    if timing:  # a path's limit-aware timing and its check, a plan's samples
        out["trajectory"] = json_ready(dict(timing))
    return out


#: Packages whose version a summary records when the run loaded them (numpy always).
USED_PACKAGES = ("scipy", "numba", "matplotlib", "mujoco")


def loaded_versions(names: tuple[str, ...]) -> dict[str, str]:
    """``{name: version}`` of each package of ``names`` this process has imported (``"?"`` without a version)."""
    import sys

    return {name: str(getattr(sys.modules[name], "__version__", "?")) for name in names if name in sys.modules}


def versions(result: SimulationResult | None = None) -> dict[str, str]:
    """varipole, Python, numpy, and each of :data:`USED_PACKAGES` this process has loaded (used by the run or its figures)."""
    out = {"varipole": __version__, "python": platform.python_version(), "numpy": np.__version__}
    out.update(loaded_versions(USED_PACKAGES))
    if result is not None and result.info.get("mujoco_version"):
        out["mujoco"] = str(result.info["mujoco_version"])
    return out


def _trajectory(scenario: Scenario) -> dict[str, Any]:
    """What the trajectory is; for waypoints (and a bag's path) the time stretch ``λ`` and the end time, s."""
    traj = scenario.trajectory
    table = scenario.source.get("trajectory")
    kind = table.get("type", "expression") if isinstance(table, Mapping) else type(traj).__name__
    out: dict[str, Any] = {"type": kind}
    if hasattr(traj, "texts"):
        out.update(x=traj.texts[0], y=traj.texts[1])
    if hasattr(traj, "time_scale") and hasattr(traj, "end_time"):
        out.update(time_scale=float(traj.time_scale), end_time=float(traj.end_time))
    return out


def _poles(scenario: Scenario) -> dict[str, Any]:
    """Both axes' PD-eigenvalues as written (``y`` spelled out when it defaults to ``x``) and the adaptation."""
    out: dict[str, Any] = {}
    for axis, poles in (("x", scenario.poles_x), ("y", scenario.poles_y)):
        schedule = getattr(poles, "nominal", poles)
        out[axis] = list(getattr(schedule, "texts", [repr(schedule)]))
    out["y_from_x"] = scenario.poles_y is scenario.poles_x
    scale = getattr(scenario.poles_x, "scale", None)
    out["adaptive"] = None if scale is None else {"min_scale": scale.min_scale, "bandwidth": scale.bandwidth,
                                                  "margin": scale.margin}  # fmt: skip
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
        header, table = run_table(scenario, result)
        write_csv(tmp / "trajectory.csv", header, table)
        if figures is not None:  # first: the summary records matplotlib's version
            (tmp / "figures").mkdir()
            figures(tmp / "figures")
        data = summary(scenario, result, backend=backend, header=header)
        (tmp / "summary.json").write_text(json.dumps(data, indent=2, ensure_ascii=False) + "\n", encoding="utf-8")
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
