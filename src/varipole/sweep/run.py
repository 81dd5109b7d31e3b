"""Running one chunk of a sweep: group its runs, one batch call of :func:`varipole.simulate` per group.

A chunk is a list of rows (the values of :meth:`Sweep.rows`). Runs that
differ only in their initial state share a scenario (time grid, controller,
robot, settings) and go through one batch call; every other column (robot and
plant parameters, control rate, limits, poles) makes a scenario of its own,
built by the scenario reader from the base's table with those values set.
Runs with sensor noise batch too, each with its own noise seed
(``simulate(..., noise_seeds=...)``), so that a run's result depends on its
row only, never on the chunk it was in.

:func:`run_chunk` is what a worker executes (in this process, another
process or a Dask worker); it returns the metric columns, never trajectories
unless asked for decimated ones.
"""

from __future__ import annotations

import copy
import json
import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from .._errors import ScenarioError, SimulationError, VaripoleError
from .metrics import failed_columns, metric_columns

__all__ = ["Plan", "run_chunk", "apply_structure", "initial_states"]


@dataclass(frozen=True)
class Plan:
    """What a worker needs to run any chunk of one sweep (small, picklable).

    Attributes
    ----------
    source : mapping
        The base scenario's table (plain dicts).
    tolerance : float
        Success tolerance, m.
    structure : tuple of str
        The row columns that change the scenario (not the initial state).
    initial : tuple of str
        The initial-state columns (``initial.KEY``).
    digest : str
        Identifies the sweep (the per-process scenario cache is keyed by it).
    inputs : tuple of str
        The plant's input names (the ``peak_<input>`` columns).
    save_every : int
        Keep every ``save_every``-th sample of each run's trajectory (0: none).
    """

    source: Mapping[str, Any]
    tolerance: float
    structure: tuple[str, ...]
    initial: tuple[str, ...]
    digest: str
    inputs: tuple[str, ...]
    save_every: int = 0


def apply_structure(source: Mapping[str, Any], values: tuple[tuple[str, Any], ...]):
    """The base scenario's table with the structural ``(key, value)`` pairs set, read by the scenario reader.

    ``poles.scale`` multiplies every pole expression (after ``poles.x`` and
    ``poles.y`` are set); ``plant.KEY`` turns ``plant = "model"`` into a
    ``[plant]`` table. Raises what :func:`varipole.scenarios.from_dict` raises.
    """
    from ..scenarios import from_dict

    data = copy.deepcopy({k: (dict(v) if isinstance(v, Mapping) else v) for k, v in source.items()})
    scale = None
    for key, value in values:
        table, name = key.split(".", 1)
        if key == "poles.scale":
            scale = value
            continue
        if key in ("poles.x", "poles.y") and isinstance(value, str):
            value = json.loads(value.replace("'", '"'))  # the column's text form
        if isinstance(value, tuple):
            value = list(value)
        if isinstance(value, (np.floating, np.integer)):
            value = value.item()
        if table == "plant" and not isinstance(data.get("plant"), dict):
            data["plant"] = {"kind": data.get("plant", "model")}
        data.setdefault(table, {})[name] = value
    if scale is not None:
        poles = data.setdefault("poles", {})
        for axis in ("x", "y"):
            if axis in poles:
                poles[axis] = [f"({float(scale)!r})*({e})" for e in poles[axis]]
    return from_dict(data)


def initial_states(scenario, rows: Mapping[str, np.ndarray], index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(y0, c0)`` of the runs ``index`` of ``rows``, shapes ``(n, n_plant_state)`` and ``(n, n_state)``.

    Absolute keys replace the base's value; ``along``/``across`` place the
    start at that offset from the desired point at t = 0 in the frame of
    the desired heading, ``heading`` and ``speed`` offset the desired
    heading and speed (the base's ``x, y``, ``theta``, ``v`` are then not used).
    """
    n = len(index)
    y_base, c_base = scenario.initial_state()
    y0, c0 = np.tile(y_base, (n, 1)), np.tile(c_base, (n, 1))
    y_names = ("x", "y", "theta") + (("v", "omega") if scenario.model == "dynamic" else ())
    c_names = ("v",) if scenario.model == "kinematic" else ("a",)

    def put(name: str, value: np.ndarray) -> None:
        if name in y_names:
            y0[:, y_names.index(name)] = value
        else:
            c0[:, c_names.index(name)] = value

    col = {k.split(".", 1)[1]: np.asarray(v, dtype=float)[index] for k, v in rows.items() if k.startswith("initial.")}
    for name in ("x", "y", "theta", "v", "a", "omega"):
        if name in col:
            put(name, col[name])
    if {"along", "across", "heading", "speed"} & set(col):
        z, dz = scenario.trajectory(0.0), scenario.trajectory(0.0, order=1)
        heading, speed = math.atan2(dz[1], dz[0]), math.hypot(dz[0], dz[1])
        if "along" in col or "across" in col:
            along, across = col.get("along", np.zeros(n)), col.get("across", np.zeros(n))
            put("x", z[0] + along * math.cos(heading) - across * math.sin(heading))
            put("y", z[1] + along * math.sin(heading) + across * math.cos(heading))
        if "heading" in col:
            put("theta", heading + col["heading"])
        if "speed" in col:
            put("v", speed + col["speed"])
    if scenario.integral:  # the disturbance observer starts on each run's own (v, ω)
        from ..integral import integral_state

        c0 = integral_state(scenario.model, y0, c0)
    return y0, c0


_SCENARIOS: dict[tuple, Any] = {}
#: Scenarios kept per process (one per distinct structure); beyond it the cache starts again.
_CACHE_SIZE = 256


def _scenario(plan: Plan, key: tuple):
    full = (plan.digest, key)
    if full not in _SCENARIOS:
        if len(_SCENARIOS) >= _CACHE_SIZE:
            _SCENARIOS.clear()
        try:
            _SCENARIOS[full] = apply_structure(plan.source, tuple(zip(plan.structure, key)))
        except VaripoleError as exc:
            _SCENARIOS[full] = exc
    return _SCENARIOS[full]


def _value(column: np.ndarray, i: int) -> Any:
    v = column[i]
    return v.item() if isinstance(v, np.generic) else v


def run_chunk(plan: Plan, rows: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Simulate the runs of one chunk; their metric columns, in the rows' order.

    Parameters
    ----------
    plan : Plan
    rows : mapping of str to ndarray, each shape (n,)
        The chunk's rows (:meth:`Sweep.rows`), ``run`` among them.

    Returns
    -------
    dict of str to ndarray, each shape (n,)
        ``run`` and the metrics of :func:`varipole.sweep.metrics.metric_columns`
        (and ``trajectory`` when :attr:`Plan.save_every`).
    """
    n = len(rows["run"])
    groups: dict[tuple, list[int]] = {}
    for i in range(n):
        groups.setdefault(tuple(_value(rows[k], i) for k in plan.structure), []).append(i)
    parts: list[tuple[np.ndarray, dict]] = []
    for key, members in groups.items():
        index = np.array(members)
        scenario = _scenario(plan, key)
        if isinstance(scenario, VaripoleError):
            parts.append((index, failed_columns(len(index), f"invalid scenario: {scenario}", plan.inputs)))
            continue
        parts.append((index, _simulate(scenario, rows, index, plan)))
    return _assemble(n, rows["run"], parts)


def _simulate(scenario, rows, index: np.ndarray, plan: Plan) -> dict[str, np.ndarray]:
    from ..simulation import simulate

    y0, c0 = initial_states(scenario, rows, index)
    seeds = None
    if scenario.sensors.active:  # each run's own noise seed: its noise does not depend on its batch
        seeds = np.asarray(rows["sensors.seed"])[index] if "sensors.seed" in rows else None
    try:
        result = simulate(
            scenario.plant(), scenario.controller(), y0, c0, duration=scenario.duration, dt=scenario.dt,
            sample_dt=scenario.sample_dt, hardware=scenario.hardware, on_failure="stop", noise_seeds=seeds,
            signals=False,
        )  # fmt: skip
    except (SimulationError, ScenarioError) as exc:  # e.g. the low-speed "error" policy: the whole call
        return failed_columns(len(index), str(exc), plan.inputs)
    cols = metric_columns(result, plan.tolerance)
    if plan.save_every:
        cols["trajectory"] = _trajectories(result, plan.save_every)
    return cols


def _trajectories(result, every: int) -> np.ndarray:
    """Each run's decimated ``(t, x, y, theta, e1, e2)`` samples as a list per run (an object column)."""
    k = slice(None, None, every)
    t = np.broadcast_to(result.t[k], result.y.shape[:-2] + result.t[k].shape)
    stacked = np.stack([t, *np.moveaxis(result.y[..., k, :3], -1, 0), result.signals["e1"][..., k],
                        result.signals["e2"][..., k]], axis=-1)  # fmt: skip
    out = np.empty(stacked.shape[0], dtype=object)
    for i in range(stacked.shape[0]):
        out[i] = stacked[i].tolist()
    return out


def _assemble(n: int, run: np.ndarray, parts: list[tuple[np.ndarray, dict]]) -> dict[str, np.ndarray]:
    names: dict[str, np.dtype] = {}
    for _, cols in parts:
        for k, v in cols.items():
            names.setdefault(k, v.dtype)
    out: dict[str, np.ndarray] = {"run": np.asarray(run)}
    for k, dtype in names.items():
        fill = {"f": np.nan, "b": False, "O": None, "i": -1}.get(dtype.kind, 0)
        col = np.full(n, fill, dtype=dtype)
        for index, cols in parts:
            if k in cols:
                col[index] = cols[k]
        out[k] = col
    return out
