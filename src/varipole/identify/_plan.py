"""An excitation drive that makes every parameter of the dynamic model observable.

The drive is a figure-eight whose phase is modulated,
``z(t) = (A sin s(t), B sin 2 s(t))`` with ``s(t) = w t + ε sin(ρ w t)``,
centred on the start, inside the floor rectangle ``W x D``
(``A = 0.45 W``, ``B = 0.45 D``). The figure-eight turns both ways with a
large turning acceleration (which sees ``m d² + I``); the modulation
changes the speed out of step with the turning (which separates ``m`` from
``d``). It never stops (the flatness law is singular at ``v = 0``).

For each shape ``(ε, ρ)`` of a small grid, the fastest ``w`` whose peaks
stay within :data:`MARGIN` of every limit (speed, wheel torques, wheel
speeds, accelerations) on the nominal robot is found by bisection; the
drive's torques follow from the model's inverse dynamics (METHOD §2), and
identification on it, with the stated noise, predicts each parameter's
standard error and the regression's condition number. The shape with the
smallest largest relative standard error among those meeting the
condition-number target is written as a scenario that ``varipole run``
accepts (sampled control at ``rate`` with a zero-order hold, data at the
same rate).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from .._errors import ScenarioError
from .._numbers import real
from ..models import RobotParams
from ..trajectories import ExpressionTrajectory
from ._data import Drive
from ._fit import identify
from ._result import CONDITION_TARGET, Identification

__all__ = ["Plan", "plan_excitation", "MARGIN", "SHAPES"]

#: Fraction of each limit the planned drive may use on the nominal robot.
MARGIN = 0.8
#: The ``(ε, ρ, β)`` grid tried: phase modulations (``ε ρ < 1`` keeps ``s`` increasing) and
#: the depth used, ``B = 0.45 β D`` (a narrower eight is a shorter loop for a slow robot).
SHAPES = tuple((e, p, q) for q in (1.0, 0.5) for e in (0.0, 0.25, 0.5) for p in (0.5, 1.5) if e * p < 0.9)
#: The tracking poles of the planned scenario (constant; three per axis).
POLES = ("-2 + 2*I", "-2 - 2*I", "-3")


@dataclass(frozen=True, eq=False)
class Plan:
    """A planned excitation drive (see :func:`plan_excitation`).

    Attributes
    ----------
    scenario : dict
        The scenario table (as :func:`varipole.scenarios.from_dict` reads it).
    toml : str
        The same, as a scenario file.
    predicted : Identification
        Identification on the planned drive of the nominal robot with the
        stated noise: the standard errors and condition number to expect.
    shape : dict
        ``A``, ``B`` (m), ``w`` (rad/s), ``epsilon``, ``rho``.
    peaks : dict
        Peak speed, wheel torque, wheel speed, accelerations on the nominal robot.
    t, reference : ndarray
        Sample times (n,) and ``(x, y, theta, v, omega, tau_r, tau_l)`` of the
        planned drive (n, 7), for a robot that drives a trajectory itself.
    """

    scenario: dict[str, Any]
    toml: str
    predicted: Identification
    shape: dict[str, float]
    peaks: dict[str, float]
    t: np.ndarray
    reference: np.ndarray


def _texts(A: float, B: float, w: float, eps: float, rho: float) -> tuple[str, str]:
    s = f"({w!r}*t + {eps!r}*sin({rho * w!r}*t))" if eps else f"({w!r}*t)"
    return f"{A!r}*sin{s}", f"{B!r}*sin(2*{s})"


def _drive(traj: ExpressionTrajectory, t: np.ndarray, robot: RobotParams) -> dict[str, np.ndarray]:
    """Speeds, accelerations and torques along a flat-output trajectory (METHOD §1-2)."""
    d1, d2, d3 = (traj(t, order=k) for k in (1, 2, 3))
    v = np.hypot(d1[:, 0], d1[:, 1])
    cross = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    omega = cross / v**2
    a = (d1[:, 0] * d2[:, 0] + d1[:, 1] * d2[:, 1]) / v
    alpha = (d1[:, 0] * d3[:, 1] - d3[:, 0] * d1[:, 1]) / v**2 - 2 * cross * a / v**3
    tau = robot.torques(v, omega, np.stack([a, alpha], axis=-1))
    theta = np.unwrap(np.arctan2(d1[:, 1], d1[:, 0]))
    z = traj(t)
    wheel = np.maximum(np.abs(v + robot.half_track * omega), np.abs(v - robot.half_track * omega)) / robot.wheel_radius
    return {"x": z[:, 0], "y": z[:, 1], "theta": theta, "v": v, "omega": omega, "a": a, "alpha": alpha,
            "tau_r": tau[:, 0], "tau_l": tau[:, 1], "wheel": wheel}  # fmt: skip


def _peaks(sig: dict[str, np.ndarray]) -> dict[str, float]:
    return {"speed": float(np.abs(sig["v"]).max()), "min_speed": float(np.abs(sig["v"]).min()),
            "wheel_torque": float(max(np.abs(sig["tau_r"]).max(), np.abs(sig["tau_l"]).max())),
            "wheel_speed": float(sig["wheel"].max()), "linear_acceleration": float(np.abs(sig["a"]).max()),
            "angular_acceleration": float(np.abs(sig["alpha"]).max()), "turning_rate": float(np.abs(sig["omega"]).max())}  # fmt: skip


def plan_excitation(
    *,
    robot: RobotParams = RobotParams(),
    floor: tuple[float, float] = (3.0, 3.0),
    max_speed: float = 1.0,
    wheel_torque: float | None = None,
    wheel_speed: float | None = None,
    linear_acceleration: float | None = None,
    angular_acceleration: float | None = None,
    duration: float = 30.0,
    rate: float = 50.0,
    noise: float = 0.01,
    condition_target: float = CONDITION_TARGET,
    name: str = "excitation",
) -> Plan:
    """Plan a drive within the limits and the floor space that makes ``m, d, I`` observable.

    Parameters
    ----------
    robot : RobotParams
        The nominal robot (a guess: its ``r`` and ``b`` should be measured);
        the planned torques are its inverse dynamics.
    floor : (float, float)
        Width (x) and depth (y) of the free floor, m, centred on the start.
    max_speed : float
        Largest forward speed, m/s.
    wheel_torque, wheel_speed, linear_acceleration, angular_acceleration : float, optional
        Actuator limits (N m, rad/s, m/s², rad/s²); the drive uses at most
        :data:`MARGIN` of each, and the scenario carries them as ``[limits]``.
    duration : float
        Length of the drive, s (at least 10).
    rate : float
        Control and recording rate, Hz.
    noise : float
        Expected measurement noise of ``v`` and ``ω``, as a fraction of their
        RMS, for the predicted standard errors.
    condition_target : float
        Largest acceptable condition number of the regression.
    name : str
        The scenario's name.

    Returns
    -------
    Plan

    Raises
    ------
    ScenarioError
        A bad option (named), or no drive within the limits meets the
        condition-number target.
    """
    from ..scenarios import NAME_RULE, from_dict

    if not isinstance(name, str) or not NAME_RULE.fullmatch(name):
        raise ScenarioError("name", "must be 1-100 characters of ASCII letters, digits, '-', '_' and '.', not "
                            f"starting with '.' (it names the scenario and its file); got {name!r}.")  # fmt: skip
    width = real(floor[0], "floor.width", positive=True, high=1e3, unit=" m")
    depth = real(floor[1], "floor.depth", positive=True, high=1e3, unit=" m")
    vmax = real(max_speed, "max_speed", positive=True, unit=" m/s")
    duration = real(duration, "duration", positive=True, low=10.0, high=3600.0, unit=" s")
    rate = real(rate, "rate", positive=True, low=10.0, high=1000.0, unit=" Hz")
    noise = real(noise, "noise", nonnegative=True, high=0.5)
    target = real(condition_target, "condition_target", positive=True, low=1.0)
    limits = {"wheel_torque": wheel_torque, "wheel_speed": wheel_speed,
              "linear_acceleration": linear_acceleration, "angular_acceleration": angular_acceleration}  # fmt: skip
    limits = {k: real(v, k, positive=True) for k, v in limits.items() if v is not None}
    caps = {"speed": vmax, **limits}
    period = 1.0 / rate
    n = int(round(duration * rate))
    duration = n * period
    dt = period / max(1, math.ceil(period / 2e-3))  # integration step: a whole fraction of the period, <= 2 ms
    t = np.arange(n + 1) * period
    A = 0.45 * width

    def within(w: float, eps: float, rho: float, B: float) -> tuple[bool, dict[str, np.ndarray]]:
        sig = _drive(ExpressionTrajectory(*_texts(A, B, w, eps, rho)), t, robot)
        peaks = _peaks(sig)
        return all(peaks[k] <= MARGIN * cap for k, cap in caps.items()), sig

    candidates = []
    for eps, rho, beta in SHAPES:
        B = 0.45 * depth * beta
        lo, hi = 1e-3, 20.0
        if not within(lo, eps, rho, B)[0]:
            continue
        for _ in range(12):
            mid = math.sqrt(lo * hi)
            lo, hi = (mid, hi) if within(mid, eps, rho, B)[0] else (lo, mid)
        w = lo
        if w * duration < 2 * math.pi:  # less than one loop of the figure-eight
            continue
        _, sig = within(w, eps, rho, B)
        drive = Drive(t, sig["v"], sig["omega"], sig["tau_r"], sig["tau_l"], torque_hold="linear", source="plan")
        sigma = (noise * float(np.sqrt(np.mean(sig["v"] ** 2))), noise * float(np.sqrt(np.mean(sig["omega"] ** 2))))
        try:
            pred = identify(drive, wheel_radius=robot.wheel_radius, half_track=robot.half_track, noise=sigma)
        except ScenarioError:
            continue
        scale = {"mass": robot.mass, "com_offset": max(robot.com_offset, 0.02 * robot.half_track), "inertia": robot.inertia}
        worst = max(e.std_error / scale[e.name] for e in pred.estimates)
        candidates.append((pred.condition_number <= target, -worst, w, eps, rho, B, sig, pred))
    if not candidates:
        raise ScenarioError("floor", f"no figure-eight fits in {width:g} m x {depth:g} m within the limits "
                            f"({', '.join(f'{k} {v:g}' for k, v in caps.items())}) for one loop in {duration:g} s; "
                            "allow more floor, speed or torque.")  # fmt: skip
    ok, _, w, eps, rho, B, sig, pred = max(candidates, key=lambda c: (c[0], c[1]))
    if not ok:
        raise ScenarioError("condition_target", f"the best drive within the limits has condition number "
                            f"{pred.condition_number:.3g}, above the target {target:g}; allow more floor, speed or "
                            "torque, or a longer drive.")  # fmt: skip
    x_text, y_text = _texts(A, B, w, eps, rho)
    scenario: dict[str, Any] = {
        "name": name,
        "description": (f"excitation for identification: figure-eight {2 * A:.3g} m x {2 * B:.3g} m, "
                        f"{w * duration / (2 * math.pi):.3g} loops, phase modulation {eps:g} at {rho:g} x"),  # fmt: skip
        "model": "dynamic",
        "duration": duration,
        "dt": dt,
        "sample_dt": period,
        "trajectory": {"x": x_text, "y": y_text},
        "poles": {"x": list(POLES)},
        "initial": {"x": 0.0, "y": 0.0, "theta": float(sig["theta"][0]), "v": float(sig["v"][0]),
                    "a": float(sig["a"][0]), "omega": float(sig["omega"][0])},  # fmt: skip
        "robot": asdict(robot),
        "control": {"rate": rate},
    }
    if limits:
        scenario["limits"] = dict(limits)
    from_dict(scenario)  # what `varipole run` will read: every rule checked now
    ref = np.stack([sig[k] for k in ("x", "y", "theta", "v", "omega", "tau_r", "tau_l")], axis=-1)
    return Plan(scenario=scenario, toml=to_toml(scenario), predicted=pred,
                shape={"A": A, "B": B, "w": w, "epsilon": eps, "rho": rho}, peaks=_peaks(sig), t=t, reference=ref)  # fmt: skip


def _value(v: Any) -> str:
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    return repr(float(v)) if isinstance(v, float) else repr(v)


def to_toml(table: dict[str, Any]) -> str:
    """A scenario table as TOML text: top-level keys first, then one ``[section]`` per sub-table."""
    lines = [f"{k} = {_value(v)}" for k, v in table.items() if not isinstance(v, dict)]
    for k, v in table.items():
        if isinstance(v, dict):
            lines += ["", f"[{k}]"] + [f"{kk} = {_value(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"
