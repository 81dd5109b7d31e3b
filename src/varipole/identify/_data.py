"""A recorded drive: the time series identification reads, checked once when built.

A :class:`Drive` holds the samples ``t, v, omega, tau_r, tau_l`` of one
robot (and, if recorded, the pose), evenly spaced in time. Building one
checks every rule the fit relies on and names the column that breaks it:
non-finite values, time that does not increase strictly or is not evenly
spaced, too few samples. :func:`read_drive` reads a finished ``varipole run``
folder (its ``trajectory.csv`` and ``summary.json``) or a CSV file.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from numpy.typing import NDArray

from .._errors import ScenarioError

__all__ = ["Drive", "read_drive", "read_bag", "is_bag", "REQUIRED_COLUMNS", "OPTIONAL_COLUMNS", "MIN_SAMPLES", "MIN_DURATION",
           "TORQUE_HOLDS"]

Array = NDArray[np.float64]

#: Columns a drive must have, in SI units: s, m/s, rad/s, N m, N m.
REQUIRED_COLUMNS = ("t", "v", "omega", "tau_r", "tau_l")
#: Columns read when present (the pose, m, m, rad); not used by the fit.
OPTIONAL_COLUMNS = ("x", "y", "theta")
#: Columns of the wheels' measured spin rates (rad/s, positive rolling forward), read when present.
WHEEL_COLUMNS = ("wheel_speed_r", "wheel_speed_l")
#: Fewest samples, and shortest duration (s), of a drive that can be identified.
MIN_SAMPLES = 100
MIN_DURATION = 5.0
#: How the recorded torques relate to the applied ones between samples: ``"zoh"``
#: (each value held until the next sample, as a digital controller does) or
#: ``"linear"`` (a continuous signal, integrated by the trapezoid rule).
TORQUE_HOLDS = ("zoh", "linear")
#: Largest relative deviation of a time step from the median step.
STEP_TOLERANCE = 1e-6
#: A file's uneven time steps are resampled to the median step unless one step exceeds this many median steps (a gap).
MAX_GAP = 3.0
#: Largest CSV read, bytes (a 30 s drive at 1 kHz is about 10 MB).
MAX_CSV_SIZE = 200_000_000


@dataclass(frozen=True, eq=False)
class Drive:
    """One recorded drive of a differential-drive robot, evenly sampled.

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample times, s; strictly increasing with a constant step.
    v, omega : array_like, shape (n,)
        Measured forward speed of the axle centre (m/s) and turning rate
        (rad/s, counter-clockwise positive).
    tau_r, tau_l : array_like, shape (n,)
        Wheel torques applied (right, left), N m; ``tau_r > tau_l`` turns
        counter-clockwise.
    pose : array_like, shape (n, 3), optional
        ``(x, y, theta)`` if recorded.
    wheel_speeds : array_like, shape (n, 2), optional
        The wheels' spin rates ``(right, left)``, rad/s, if recorded (to
        estimate ``r`` and ``b``, :func:`~varipole.identify.fit_geometry`).
    notes : tuple of str
        What reading did to the data (a resampling), passed on as warnings.
    torque_hold : {"zoh", "linear"}
        See :data:`TORQUE_HOLDS`.
    source : str
        Where the data came from, for messages and the report.

    Raises
    ------
    ScenarioError
        Naming the column: a wrong shape, a non-finite value (its row and
        time), time not strictly increasing or not evenly spaced, fewer than
        :data:`MIN_SAMPLES` samples or shorter than :data:`MIN_DURATION`.
    """

    t: Array
    v: Array
    omega: Array
    tau_r: Array
    tau_l: Array
    pose: Array | None = None
    torque_hold: str = "zoh"
    source: str = "arrays"
    wheel_speeds: Array | None = None
    notes: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        columns = {name: getattr(self, name) for name in REQUIRED_COLUMNS}
        n = None
        for name, value in columns.items():
            try:
                arr = np.array(value, dtype=float)
            except (TypeError, ValueError):
                raise ScenarioError(name, "must be an array of numbers.") from None
            if arr.ndim != 1:
                raise ScenarioError(name, f"must be 1-D (one robot); got shape {arr.shape}.")
            if n is not None and arr.size != n:
                raise ScenarioError(name, f"must have as many samples as `t` ({n}); got {arr.size}.")
            n = arr.size
            object.__setattr__(self, name, arr)
        for name, names in (("pose", OPTIONAL_COLUMNS), ("wheel_speeds", WHEEL_COLUMNS)):
            value = getattr(self, name)
            if value is None:
                continue
            arr = np.array(value, dtype=float)
            if arr.shape != (n, len(names)):
                raise ScenarioError(name, f"must have shape ({n}, {len(names)}): {', '.join(names)}; got {arr.shape}.")
            if not np.isfinite(arr).all():
                i, j = np.argwhere(~np.isfinite(arr))[0]
                raise ScenarioError(names[j], f"must be finite; row {i} is {float(arr[i, j])!r}.")
            object.__setattr__(self, name, arr)
        if self.torque_hold not in TORQUE_HOLDS:
            raise ScenarioError("torque_hold", f"must be one of {', '.join(map(repr, TORQUE_HOLDS))}; "
                                f"got {self.torque_hold!r}.")  # fmt: skip
        t = self.t
        for name in REQUIRED_COLUMNS:
            bad = ~np.isfinite(getattr(self, name))
            if bad.any():
                i = int(np.argmax(bad))
                when = f" (t = {t[i]:.6g} s)" if name != "t" and math.isfinite(t[i]) else ""
                raise ScenarioError(name, f"must be finite; row {i}{when} is {float(getattr(self, name)[i])!r}.")
        if n < MIN_SAMPLES:
            raise ScenarioError("t", f"the drive is too short: at least {MIN_SAMPLES} samples are needed; got {n}.")
        step = np.diff(t)
        if not (step > 0).all():
            i = int(np.argmax(~(step > 0)))
            raise ScenarioError("t", f"must increase strictly; row {i + 1} (t = {t[i + 1]:.9g} s) does not come "
                                f"after row {i} (t = {t[i]:.9g} s).")  # fmt: skip
        dt = float(np.median(step))
        off = np.abs(step - dt) > STEP_TOLERANCE * dt + 1e-12
        if off.any():
            i = int(np.argmax(off))
            raise ScenarioError("t", f"must be evenly spaced (the differentiator needs a constant step); the median "
                                f"step is {dt:.6g} s but row {i + 1} comes {step[i]:.6g} s after row {i}. "
                                "Resample the recording to a constant rate first.")  # fmt: skip
        if t[-1] - t[0] < MIN_DURATION:
            raise ScenarioError("t", f"the drive is too short: at least {MIN_DURATION:g} s are needed; "
                                f"got {t[-1] - t[0]:.6g} s.")  # fmt: skip

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.t.size)

    @property
    def dt(self) -> float:
        """The sample step, s."""
        return float((self.t[-1] - self.t[0]) / (self.t.size - 1))

    @property
    def rate(self) -> float:
        """Samples per second, Hz."""
        return 1.0 / self.dt

    @property
    def duration(self) -> float:
        """Time covered, s."""
        return float(self.t[-1] - self.t[0])

    def with_noise(self, *, v: float, omega: float, seed: int) -> Drive:
        """A copy with seeded Gaussian noise of standard deviations ``v`` (m/s), ``omega`` (rad/s) added to the speeds."""
        rng = np.random.default_rng(seed)
        return Drive(self.t, self.v + v * rng.standard_normal(self.n), self.omega + omega * rng.standard_normal(self.n),
                     self.tau_r, self.tau_l, pose=self.pose, torque_hold=self.torque_hold,
                     source=f"{self.source} + noise (seed {seed})", wheel_speeds=self.wheel_speeds)  # fmt: skip


def _read_bytes(path: Path, field: str) -> bytes:
    try:
        size = path.stat().st_size
        if not path.is_file():
            raise ScenarioError(field, f"{str(path)!r} is not a regular file.")
        if size > MAX_CSV_SIZE:
            raise ScenarioError(field, f"{str(path)!r} is {size} bytes; at most {MAX_CSV_SIZE} are read.")
        return path.read_bytes()
    except OSError as exc:
        raise ScenarioError(field, f"cannot read {str(path)!r}: {exc.strerror or exc}.") from None


def _read_table(path: Path, field: str) -> dict[str, Array]:
    """The numeric columns of a CSV file with a header line, by name."""
    try:
        text = _read_bytes(path, field).decode("utf-8-sig")
    except UnicodeDecodeError:
        raise ScenarioError(field, f"{str(path)!r} is not UTF-8 text.") from None
    rows = list(csv.reader(io.StringIO(text)))
    rows = [r for r in rows if r and not (len(r) == 1 and not r[0].strip())]
    if not rows:
        raise ScenarioError(field, f"{str(path)!r} is empty; it needs a header line naming its columns.")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        raise ScenarioError(field, f"{str(path)!r} has no column {missing[0]!r}; a drive needs the columns "
                            f"{', '.join(REQUIRED_COLUMNS)} (header found: {', '.join(header)[:200]}).")  # fmt: skip
    wanted = {c: header.index(c) for c in REQUIRED_COLUMNS + OPTIONAL_COLUMNS + WHEEL_COLUMNS if c in header}
    out = {c: np.empty(len(rows) - 1) for c in wanted}
    for i, row in enumerate(rows[1:]):
        if len(row) != len(header):
            raise ScenarioError(field, f"{str(path)!r} line {i + 2} has {len(row)} fields; the header has {len(header)}.")
        for c, j in wanted.items():
            try:
                out[c][i] = float(row[j])
            except ValueError:
                raise ScenarioError(c, f"must be a number; line {i + 2} of {str(path)!r} holds {row[j][:40]!r}.") from None
    return out


def read_drive(path: str | os.PathLike[str], *, torque_hold: str | None = None,
               bag: Mapping[str, Any] | None = None) -> tuple[Drive, Mapping[str, Any]]:  # fmt: skip
    """Read a drive from a ``varipole run`` output folder, a CSV file or a ROS 2 bag.

    Parameters
    ----------
    path : path-like
        A folder holding ``trajectory.csv`` and ``summary.json`` of a finished
        dynamic-model run, or a CSV file with a header line and the columns
        ``t, v, omega, tau_r, tau_l`` (SI units), optionally ``x, y, theta``
        and ``wheel_speed_r, wheel_speed_l`` (rad/s),
        or a ROS 2 bag (a folder with ``metadata.yaml``, or a ``.mcap`` /
        ``.db3`` file; see :func:`read_bag`).
    torque_hold : {"zoh", "linear"}, optional
        Overrides what the run recorded (sampled control: ``"zoh"``,
        continuous: ``"linear"``); a CSV defaults to ``"zoh"``.
    bag : mapping, optional
        Options of :func:`read_bag` (``odom_topic``,
        ``effort_topic``, ``right_first``).

    Returns
    -------
    drive : Drive
    known : mapping
        What the run folder says about the robot: ``wheel_radius``,
        ``half_track``, ``wheel_torque`` (the torque limit, or None), ``robot``
        (the parameters the controller believed) and ``plant``; empty for a CSV.

    Raises
    ------
    ScenarioError
        ``DATA`` cannot be read or lacks a column (named), a kinematic run,
        or a rule of :class:`Drive` is broken.
    """
    p = Path(path)
    known: dict[str, Any] = {}
    if is_bag(p):
        return read_bag(p, **(bag or {})), known
    if p.is_dir():
        csv_path, summary_path = p / "trajectory.csv", p / "summary.json"
        if not csv_path.is_file() or not summary_path.is_file():
            raise ScenarioError("DATA", f"{str(p)!r} is a folder but not a finished run's: it needs trajectory.csv "
                                "and summary.json (the outputs of `varipole run`).")  # fmt: skip
        try:
            summary = json.loads(_read_bytes(summary_path, "DATA").decode("utf-8"))
            params = summary["parameters"]
            model = summary["model"]
        except (ValueError, KeyError, TypeError):
            raise ScenarioError("DATA", f"{str(summary_path)!r} is not a varipole run summary.") from None
        if model != "dynamic":
            raise ScenarioError("DATA", f"{str(p)!r} is a {model} run: it has no wheel torques; identify a "
                                "dynamic-model run.")  # fmt: skip
        robot = dict(params.get("robot") or {})
        plant_robot = dict(params.get("plant_robot") or robot)
        known = {
            "wheel_radius": plant_robot.get("wheel_radius"),
            "half_track": plant_robot.get("half_track"),
            "wheel_torque": (params.get("limits") or {}).get("wheel_torque"),
            "robot": robot,
            "plant_robot": plant_robot,
            "plant": params.get("plant", "model"),
        }
        sampled = bool((summary.get("run") or {}).get("sampled", False))
        hold = torque_hold or ("zoh" if sampled else "linear")
        table = _read_table(csv_path, "DATA")
        source = str(p)
    else:
        if not p.exists():
            raise ScenarioError("DATA", f"{str(p)!r} does not exist; give a run folder or a CSV file.")
        table = _read_table(p, "DATA")
        hold = torque_hold or "zoh"
        source = str(p)
    table, notes = _evenly_sampled(table, source)
    pose = np.stack([table[c] for c in OPTIONAL_COLUMNS], axis=-1) if all(c in table for c in OPTIONAL_COLUMNS) else None
    wheels = np.stack([table[c] for c in WHEEL_COLUMNS], axis=-1) if all(c in table for c in WHEEL_COLUMNS) else None
    drive = Drive(*(table[c] for c in REQUIRED_COLUMNS), pose=pose, torque_hold=hold, source=source, wheel_speeds=wheels,
                  notes=notes)  # fmt: skip
    return drive, known


def _evenly_sampled(table: dict[str, Array], source: str) -> tuple[dict[str, Array], tuple[str, ...]]:
    """``table`` resampled at its median step if its time steps are uneven (jitter), with a note; else as it is.

    Speeds, pose (heading unwrapped) and wheel speeds are interpolated
    linearly, torques held from the last sample at or before each time (a
    command applies until the next). Time that does not increase strictly,
    or a step longer than :data:`MAX_GAP` median steps (a dropout: nothing
    to interpolate), is left for :class:`Drive` to refuse, naming the row.
    """
    t = table["t"]
    step = np.diff(t)
    if t.size < 3 or not np.isfinite(t).all() or not (step > 0).all():
        return table, ()
    dt = float(np.median(step))
    if not (np.abs(step - dt) > STEP_TOLERANCE * dt + 1e-12).any():
        return table, ()
    worst = int(np.argmax(step))
    if step[worst] > MAX_GAP * dt:
        raise ScenarioError("t", f"has a gap of {step[worst]:.6g} s after row {worst} (t = {t[worst]:.9g} s), more than "
                            f"{MAX_GAP:g} times the median step {dt:.6g} s: a dropout; cut the recording there.")  # fmt: skip
    grid = t[0] + dt * np.arange(int(np.floor((t[-1] - t[0]) / dt + 1e-9)) + 1)
    held = np.searchsorted(t, grid + 1e-9 * dt, side="right") - 1
    out = {}
    for name, col in table.items():
        if name in ("tau_r", "tau_l"):
            out[name] = col[held]
        elif name == "theta":
            out[name] = np.interp(grid, t, np.unwrap(col))
        else:
            out[name] = np.interp(grid, t, col)
    out["t"] = grid
    jitter = float(np.abs(step - dt).max() / dt)
    note = (f"{source}: the time steps vary (by up to {100 * jitter:.3g} % of the median {dt:.6g} s); resampled at "
            "the median step (speeds interpolated, torques held).")  # fmt: skip
    return out, (note,)


def is_bag(path: Path) -> bool:
    """A ROS 2 bag folder (``metadata.yaml``) or a bag file (``.mcap``, ``.db3``)."""
    return (path.is_dir() and (path / "metadata.yaml").is_file()) or path.suffix in (".mcap", ".db3")


def read_bag(path: str | os.PathLike[str], *, odom_topic: str = "/odom",
             effort_topic: str = "/effort_controller/commands", right_first: bool = False) -> Drive:  # fmt: skip
    """The drive recorded in a ROS 2 bag: see :func:`varipole.identify._bag.bag_columns` (needs rosbags)."""
    from ._bag import bag_columns

    cols = bag_columns(path, odom_topic=odom_topic, effort_topic=effort_topic, right_first=right_first)
    return Drive(**cols, torque_hold="zoh", source=str(path))
