"""The sweep file: a base scenario, axes (a grid or seeded random draws), the success rule.

A sweep file is TOML::

    base = "paper-kinematic"        # a built-in name, or a scenario file (relative to the sweep file)
    runs = 1000                     # draws of the random axes (grid axes multiply)
    seed = 1                        # seeds every random axis (and the per-run noise seeds)
    [axes."initial.across"]         # m, start offset across the desired path
    uniform = [-1.0, 1.0]
    [axes."initial.heading"]        # rad, heading offset from the desired heading
    values = [-1.5, -0.75, 0.0, 0.75, 1.5]
    [axes."plant.mass"]             # the simulated robot 30 % lighter to 30 % heavier
    factor = { normal = [1.0, 0.1], bounds = [0.7, 1.3] }
    [success]
    tolerance = 0.01                # m: settled within this by the end

An axis holds exactly one of ``values = [...]``, ``linspace = [start, stop,
count]`` (grid axes), ``uniform = [low, high]`` or ``normal = [mean, sd]``
with optional ``bounds = [low, high]`` (random axes, redrawn until within the
bounds); ``factor = {...}`` holds one of the same and multiplies the base
scenario's value. Axis keys are listed in :data:`AXIS_KEYS`.

Runs are numbered grid point major: run ``g * runs + d`` is grid point ``g``
(the grid axes' product, in file order) with draw ``d`` of every random axis;
every grid point sees the same draws. Axis ``k`` draws from
``SeedSequence(seed, spawn_key=(crc32(key),))``, so adding an axis changes no
other axis's draws.
"""

from __future__ import annotations

import hashlib
import itertools
import math
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .._errors import ScenarioError
from .._numbers import describe, real, whole
from ..models import RobotParams

__all__ = ["Axis", "Sweep", "load_sweep", "sweep_from_dict", "AXIS_KEYS", "MAX_RUNS"]

#: The initial-state keys: absolute (``x, y, theta, v`` and, dynamic, ``a, omega``) or offsets from the
#: desired state at t = 0 (``along``/``across`` the desired heading, m; ``heading``, rad; ``speed``, m/s).
INITIAL_KEYS = ("x", "y", "theta", "v", "a", "omega", "along", "across", "heading", "speed")
_ROBOT = tuple(RobotParams.__dataclass_fields__)
#: Every key an axis may sweep, by table.
AXIS_KEYS: Mapping[str, tuple[str, ...]] = {
    "initial": INITIAL_KEYS,
    "robot": _ROBOT,
    "plant": _ROBOT,
    "control": ("rate", "delay", "low_speed", "v_min"),
    "sensors": ("x", "y", "theta", "v", "omega", "seed"),
    "limits": ("wheel_torque", "wheel_speed", "linear_acceleration", "angular_acceleration"),
    "poles": ("scale", "x", "y"),
}
#: Keys whose values are not real numbers: grid (``values``) only, never drawn or a factor.
_NOT_REAL = {"control.low_speed": "a string", "poles.x": "a list of pole expressions",
             "poles.y": "a list of pole expressions"}  # fmt: skip
#: Keys whose values are whole numbers: grid only.
_WHOLE = {"control.delay", "sensors.seed"}
#: Most runs one sweep may hold (grid points times draws).
MAX_RUNS = 10**9
#: Most grid values one axis may list.
MAX_VALUES = 100_000
_TOP_KEYS = ("base", "runs", "seed", "axes", "success", "description")
_KINDS = ("values", "linspace", "uniform", "normal")


@dataclass(frozen=True)
class Axis:
    """One swept key.

    Attributes
    ----------
    key : str
        ``table.name``, e.g. ``"initial.across"``, ``"plant.mass"``.
    kind : {"values", "linspace", "uniform", "normal"}
    values : tuple
        The grid values (``values``, ``linspace``), else empty.
    params : tuple of float
        ``(low, high)`` of ``uniform``, ``(mean, sd)`` of ``normal``.
    bounds : tuple of float or None
        ``(low, high)`` a ``normal`` draw is kept within.
    factor : bool
        The values multiply the base scenario's value (:attr:`Sweep.base_values`).
    """

    key: str
    kind: str
    values: tuple = ()
    params: tuple[float, ...] = ()
    bounds: tuple[float, float] | None = None
    factor: bool = False

    @property
    def grid(self) -> bool:
        return self.kind in ("values", "linspace")

    @property
    def initial(self) -> bool:
        """An initial-state axis: its runs batch together in one call."""
        return self.key.startswith("initial.")

    def draw(self, runs: int, seed: int) -> np.ndarray:
        """The ``runs`` draws of a random axis, shape ``(runs,)``, from its own seeded stream."""
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(zlib.crc32(self.key.encode()),)))
        if self.kind == "uniform":
            return rng.uniform(self.params[0], self.params[1], runs)
        out = rng.normal(self.params[0], self.params[1], runs)
        if self.bounds is None:
            return out
        for _ in range(10_000):  # redraw what falls outside the bounds (deterministic, given the seed)
            bad = (out < self.bounds[0]) | (out > self.bounds[1])
            if not bad.any():
                return out
            out[bad] = rng.normal(self.params[0], self.params[1], int(bad.sum()))
        raise ScenarioError(f"axes.{self.key}.bounds", "keep too little of the normal distribution to draw from.")


@dataclass(frozen=True)
class Sweep:
    """A validated sweep: the base scenario, the axes, the count and the seed.

    Attributes
    ----------
    base : str
        As written in the file (a built-in name or a path).
    scenario : Scenario
        The base scenario.
    base_path : Path or None
        The base scenario's file, if it is one.
    runs : int
        Draws of the random axes.
    seed : int
    axes : tuple of Axis
    tolerance : float
        Success: the position error within this (m) from the settling time to the end.
    text : str
        The sweep file as read, for the record.
    path : Path or None
    """

    base: str
    scenario: Any
    base_path: Path | None
    runs: int
    seed: int
    axes: tuple[Axis, ...]
    tolerance: float
    text: str = ""
    path: Path | None = None
    description: str = ""
    _draws: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def grid_axes(self) -> tuple[Axis, ...]:
        return tuple(a for a in self.axes if a.grid)

    @property
    def random_axes(self) -> tuple[Axis, ...]:
        return tuple(a for a in self.axes if not a.grid)

    @property
    def grid_size(self) -> int:
        return math.prod(len(a.values) for a in self.grid_axes)

    @property
    def count(self) -> int:
        """Runs in the sweep: grid points times draws."""
        return self.grid_size * self.runs

    @property
    def digest(self) -> str:
        """SHA-256 of the sweep file's text and the base scenario's source: what a resumed run must match."""
        h = hashlib.sha256(self.text.encode())
        h.update(repr(sorted(_plain(self.scenario.source).items())).encode())
        return h.hexdigest()

    @property
    def noisy(self) -> bool:
        """Whether runs may have sensor noise: each then gets its own seed (column ``sensors.seed``)."""
        return self.scenario.sensors.active or any(
            a.key.startswith("sensors.") and a.key != "sensors.seed" for a in self.axes
        )

    def base_value(self, key: str) -> Any:
        """The base scenario's value of an axis key (what a factor multiplies)."""
        table, name = key.split(".", 1)
        sc = self.scenario
        if table == "initial":
            return sc.initial.get(name, 0.0 if name in ("along", "across", "heading", "speed") else None)
        if table == "poles":
            return 1.0 if name == "scale" else None
        obj = {"robot": sc.robot, "plant": sc.plant_robot, "control": sc.control, "sensors": sc.sensors,
               "limits": sc.limits}[table]  # fmt: skip
        return getattr(obj, name)

    def draws(self, axis: Axis) -> np.ndarray:
        if axis.key not in self._draws:
            self._draws[axis.key] = axis.draw(self.runs, self.seed)
        return self._draws[axis.key]

    def rows(self, start: int, stop: int) -> dict[str, np.ndarray]:
        """The drawn and grid values of runs ``start <= run < stop``: one array per column.

        Columns: ``run``; each axis's key (the value simulated); ``KEY.factor``
        for factor axes; ``sensors.seed`` (each run's own noise seed) when
        :attr:`noisy` and no axis sets it.
        """
        run = np.arange(start, stop, dtype=np.int64)
        g, d = np.divmod(run, self.runs)
        out: dict[str, np.ndarray] = {"run": run}
        sizes = [len(a.values) for a in self.grid_axes]
        idx = np.unravel_index(g, sizes) if sizes else ()
        for axis, i in zip(self.grid_axes, idx):
            values = np.array(axis.values, dtype=object)[i]
            out.update(self._columns(axis, values))
        for axis in self.random_axes:
            out.update(self._columns(axis, self.draws(axis)[d]))
        if self.noisy and "sensors.seed" not in out:
            out["sensors.seed"] = np.array([run_seed(self.seed, int(r)) for r in run], dtype=np.int64)
        return out

    def _columns(self, axis: Axis, values: np.ndarray) -> dict[str, np.ndarray]:
        if axis.key in _NOT_REAL:
            return {axis.key: np.array([v if isinstance(v, str) else repr(list(v)) for v in values], dtype=object)}
        if axis.key in _WHOLE:
            return {axis.key: values.astype(np.int64)}
        values = values.astype(float)
        if axis.factor:
            return {axis.key: values * float(self.base_value(axis.key)), f"{axis.key}.factor": values}
        return {axis.key: values}


def run_seed(seed: int, run: int) -> int:
    """The noise seed of run ``run``: its own stream of the sweep's seed, whatever the chunking."""
    return int(np.random.SeedSequence(seed, spawn_key=(zlib.crc32(b"sensors.seed"), run)).generate_state(1)[0])


def _plain(value: Any) -> Any:
    """Mappings (also read-only ones) as plain dicts, recursively."""
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_plain(v) for v in value]
    return value


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep file (the rules of scenario files: UTF-8 TOML, bounded size)."""
    from .._toml import decode, parse, read_file

    path = Path(path)
    origin = repr(str(path))
    text = decode(read_file(str(path), "sweep"), origin, "sweep")
    return sweep_from_dict(parse(text, origin, "sweep"), text=text, path=path)


def sweep_from_dict(data: Mapping[str, Any], *, text: str = "", path: Path | None = None) -> Sweep:
    """Validate a sweep table (as read from TOML) and build the :class:`Sweep`.

    Raises
    ------
    ScenarioError
        The first broken rule, naming its key (``axes."plant.mass".factor.normal``...).
    """
    from .. import scenarios

    if not isinstance(data, Mapping):
        raise ScenarioError("sweep", f"must be a table; got {describe(data)}.")
    _keys(data, _TOP_KEYS, "")
    base = data.get("base")
    if not isinstance(base, str) or not base:
        raise ScenarioError("base", f"must name a built-in scenario or a scenario file; got {describe(base)}.")
    base_path = None
    if base.endswith(".toml") or "/" in base:
        base_path = Path(base) if Path(base).is_absolute() or path is None else path.parent / base
        try:
            scenario = scenarios.load(base_path)
        except ScenarioError as exc:
            raise ScenarioError("base", f"{base!r}: {exc}") from None
    else:
        try:
            scenario = scenarios.builtin(base)
        except ScenarioError as exc:
            raise ScenarioError("base", exc.message) from None
    if scenario.plant_kind != "model":
        raise ScenarioError("base", f"sweeps simulate the model plant; {base!r} has plant = {scenario.plant_kind!r}.")
    runs = whole(data.get("runs", 1), "runs", minimum=1)
    axes_t = data.get("axes", {})
    if not isinstance(axes_t, Mapping):
        raise ScenarioError("axes", f"must be a table of axes; got {describe(axes_t)}.")
    axes = tuple(_axis(key, table, scenario.model) for key, table in axes_t.items())
    random = [a for a in axes if not a.grid]
    if random and "seed" not in data:
        raise ScenarioError("seed", f"is missing: the random axis {random[0].key!r} draws from it (a whole number).")
    seed = whole(data.get("seed", 0), "seed", minimum=0)
    if not random and "runs" in data and not scenario.sensors.active and runs > 1:
        raise ScenarioError("runs", "repeats the random draws, but no axis is random and there is no noise; "
                            f"leave it out (the grid gives the runs); got {runs}.")  # fmt: skip
    success = data.get("success", {})
    if not isinstance(success, Mapping):
        raise ScenarioError("success", f"must be a table; got {describe(success)}.")
    _keys(success, ("tolerance",), "success")
    tolerance = real(success.get("tolerance", 0.01), "success.tolerance", positive=True)
    description = data.get("description", "")
    if not isinstance(description, str) or len(description) > 1000:
        raise ScenarioError("description", f"must be a string of at most 1000 characters; got {describe(description)}.")
    sweep = Sweep(base=base, scenario=scenario, base_path=base_path, runs=runs, seed=seed, axes=axes,
                  tolerance=tolerance, text=text, path=path, description=description)  # fmt: skip
    if sweep.count > MAX_RUNS:
        raise ScenarioError("runs", f"the sweep holds {sweep.count} runs (grid points x runs), more than {MAX_RUNS}.")
    _check_initial(axes, scenario.model)
    _check_against_base(sweep)
    return sweep


def _keys(table: Mapping[str, Any], allowed: tuple[str, ...], where: str) -> None:
    for k in table:
        if k not in allowed:
            name = f"{where}.{k}" if where else k
            raise ScenarioError(name, f"is not a key of a sweep{' ' + where + ' table' if where else ' file'}; "
                                f"the keys are {', '.join(allowed)}.")  # fmt: skip


def _axis(key: str, table: Any, model: str) -> Axis:
    where = f"axes.{key}"
    parts = key.split(".")
    if len(parts) != 2 or parts[0] not in AXIS_KEYS or parts[1] not in AXIS_KEYS[parts[0]]:
        tables = "; ".join(f"{t}.{{{','.join(k)}}}" for t, k in AXIS_KEYS.items())
        raise ScenarioError(where, f"is not a key a sweep can vary; the keys are {tables}.")
    if model == "kinematic" and key in ("initial.a", "initial.omega", "sensors.v", "sensors.omega",
                                        "limits.wheel_torque"):  # fmt: skip
        raise ScenarioError(where, "applies to the dynamic model only; the base scenario is kinematic.")
    if not isinstance(table, Mapping):
        raise ScenarioError(where, f"must be a table with one of {', '.join(_KINDS)} or factor; got {describe(table)}.")
    factor = "factor" in table
    if factor:
        _keys(table, ("factor",), where)
        table, where = table["factor"], f"{where}.factor"
        if not isinstance(table, Mapping):
            raise ScenarioError(where, f"must be a table with one of {', '.join(_KINDS)}; got {describe(table)}.")
        if key in _NOT_REAL or key in _WHOLE:
            raise ScenarioError(where, f"cannot scale {_NOT_REAL.get(key, 'a whole number')}: give `values`.")
    _keys(table, _KINDS + ("bounds",), where)
    kinds = [k for k in _KINDS if k in table]
    if len(kinds) != 1:
        raise ScenarioError(where, f"must hold exactly one of {', '.join(_KINDS)}; got "
                            f"{', '.join(kinds) if kinds else 'none'}.")  # fmt: skip
    kind = kinds[0]
    name = f"{where}.{kind}"
    if "bounds" in table and kind != "normal":
        raise ScenarioError(f"{where}.bounds", "applies to `normal` draws only.")
    if kind != "values" and (key in _NOT_REAL or key in _WHOLE):
        raise ScenarioError(name, f"{key} takes {_NOT_REAL.get(key, 'whole numbers')}: give `values`.")
    if kind == "values":
        values = table["values"]
        if not isinstance(values, list) or not values or len(values) > MAX_VALUES:
            raise ScenarioError(name, f"must be a list of 1 to {MAX_VALUES} values; got {describe(values)}.")
        return Axis(key, kind, values=tuple(_value(key, v, f"{name}[{i}]", factor) for i, v in enumerate(values)),
                    factor=factor)  # fmt: skip
    if kind == "linspace":
        spec = _pair(table[kind], name, 3)
        start, stop = (real(v, f"{name}[{i}]") for i, v in enumerate(spec[:2]))
        n = whole(spec[2], f"{name}[2]", minimum=1, maximum=MAX_VALUES, noun="whole number of values")
        return Axis(key, kind, values=tuple(np.linspace(start, stop, n).tolist()), factor=factor)
    a, b = (real(v, f"{name}[{i}]") for i, v in enumerate(_pair(table[kind], name, 2)))
    if kind == "uniform" and not a < b:
        raise ScenarioError(name, f"must be [low, high] with low < high; got [{a:g}, {b:g}].")
    if kind == "normal":
        real(b, f"{name}[1]", positive=True)
    bounds = None
    if "bounds" in table:
        lo, hi = (real(v, f"{where}.bounds[{i}]") for i, v in enumerate(_pair(table["bounds"], f"{where}.bounds", 2)))
        if not lo < hi:
            raise ScenarioError(f"{where}.bounds", f"must be [low, high] with low < high; got [{lo:g}, {hi:g}].")
        bounds = (lo, hi)
    return Axis(key, kind, params=(a, b), bounds=bounds, factor=factor)


def _pair(value: Any, name: str, n: int) -> list:
    if not isinstance(value, list) or len(value) != n:
        shape = "[start, stop, count]" if n == 3 else "[a, b]"
        raise ScenarioError(name, f"must be a list {shape}; got {describe(value)}.")
    return value


def _value(key: str, v: Any, name: str, factor: bool) -> Any:
    if key == "control.low_speed":
        if not isinstance(v, str):
            raise ScenarioError(name, f"must be a string; got {describe(v)}.")
        return v
    if key in ("poles.x", "poles.y"):
        if not isinstance(v, list) or not all(isinstance(e, str) for e in v):
            raise ScenarioError(name, f"must be a list of pole expressions (strings); got {describe(v)}.")
        return tuple(v)
    if key in _WHOLE:
        return whole(v, name, minimum=0)
    return real(v, name)


def _check_initial(axes: tuple[Axis, ...], model: str) -> None:
    keys = {a.key.split(".", 1)[1] for a in axes if a.initial}
    for absolute, relative in ((("x", "y"), ("along", "across")), (("theta",), ("heading",)), (("v",), ("speed",))):
        both = [k for k in absolute if k in keys], [k for k in relative if k in keys]
        if both[0] and both[1]:
            raise ScenarioError(f"axes.initial.{both[1][0]}", f"and axes.initial.{both[0][0]} both set the start; "
                                "sweep one of them.")  # fmt: skip


#: Most values of one structural axis checked against the scenario rules when the file is read.
_CHECKED = 20


def _check_against_base(sweep: Sweep) -> None:
    """Each structural axis's values (a sample of them; a random axis's bounds) must make a valid scenario.

    Any other value a run meets and the scenario rules refuse fails that run
    alone (its ``failure`` column says why).
    """
    from .run import apply_structure

    for axis in sweep.axes:
        if axis.initial:
            continue
        base = sweep.base_value(axis.key)
        if axis.factor and (base is None or base == 0):
            raise ScenarioError(f"axes.{axis.key}.factor", f"the base scenario has no value of {axis.key} to scale "
                                f"({base!r}): give absolute values.")  # fmt: skip
        if axis.grid:
            values = list(axis.values)
            if len(values) > _CHECKED:
                values = [values[int(i)] for i in np.linspace(0, len(values) - 1, _CHECKED)]
        elif axis.kind == "uniform":
            values = list(axis.params)
        elif axis.bounds is not None:
            values = list(axis.bounds)
        else:
            values = [axis.params[0]]
        for v in values:
            if axis.factor:
                v = v * base
            try:
                apply_structure(sweep.scenario.source, ((axis.key, v),))
            except ScenarioError as exc:
                raise ScenarioError(f"axes.{axis.key}", f"the value {v!r} breaks a scenario rule: {exc}") from None


def grid_points(sweep: Sweep) -> list[tuple]:
    """Every grid point, in run order (the first grid axis slowest)."""
    return list(itertools.product(*(a.values for a in sweep.grid_axes)))
