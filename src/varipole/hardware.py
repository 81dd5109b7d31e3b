"""What a real robot adds to the paper's ideal world: sampling, sensors, actuator limits.

Three frozen, self-validating settings:

* :class:`ControlSettings`: the controller's rate (zero-order hold), a
  measurement delay of whole samples, and the low-speed policy of the laws
  (which divide by ``v``);
* :class:`SensorNoise`: seeded Gaussian noise on the measured state;
* :class:`Limits`: wheel torque and wheel speed limits, and optional linear
  and angular acceleration limits.

and the functions that enforce the limits on a command (batch-first, in the
component form of :mod:`varipole._kernels` so they also run compiled).

Wheel speeds follow from the body velocities: ``ω_r = (v + b ω)/r`` and
``ω_l = (v - b ω)/r`` (``r`` wheel radius, ``b`` half track).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from ._errors import ScenarioError
from ._numbers import MAX_MAGNITUDE, real, whole
from .models import RobotParams

__all__ = ["ControlSettings", "SensorNoise", "Limits", "Hardware", "LOW_SPEED_POLICIES", "HOLDS", "apply_limits"]

#: ``error``: stop the run when ``|v| < v_min``; ``guard``: use
#: ``sign(v) max(|v|, v_min)`` in the divisions of laws (7) and (15), which
#: keeps the commands bounded through stops and reversals; ``none``: the
#: paper's law as is.
LOW_SPEED_POLICIES = ("guard", "error", "none")

#: What a digital controller holds over each period. ``sample``: the law at the
#: sample (emulation of the continuous law: the held command lags the
#: continuous one by half a period on average, an error first order in the
#: period). ``midpoint``: the law at the middle of the period, at the state the
#: controller's model predicts under the sample's command and with the internal
#: state and the reference advanced to then: the held command is the
#: continuous law's mean over the period to second order (the tracking error
#: the hold adds is second order in the period). ``auto`` (the default):
#: ``midpoint`` where there is a control rate and the controller has a model
#: to predict with (a kinematic or dynamic model, or a MuJoCo body of one),
#: ``sample`` otherwise (continuous control, a loop sampled at every ``dt``
#: only for noise or limits, a plant of another model).
HOLDS = ("auto", "sample", "midpoint")

#: Default threshold (m/s) of the low-speed guard, shared by scenario files
#: (``[control] v_min``) and the controllers of the Python API: the law is
#: the paper's wherever ``|v| >= V_MIN``.
V_MIN = 0.02


def _positive(owner: str, name: str, value: float | None, *, optional: bool = True) -> float | None:
    if value is None and optional:
        return None
    return real(value, f"{owner}.{name}", positive=True)


@dataclass(frozen=True)
class ControlSettings:
    """How the controller runs.

    Parameters
    ----------
    rate : float or None
        Control rate in Hz (at least 1), commands held between samples; ``None``
        evaluates the law continuously (at every integration stage).
    delay : int
        Measurement delay in whole control samples (0 = none); needs ``rate``.
    low_speed : {"guard", "error", "none"}
        See :data:`LOW_SPEED_POLICIES`.
    v_min : float
        Speed threshold of the low-speed policy, m/s.
    time_scaling : bool
        Slow the reference's clock when a command exceeds a limit
        (:mod:`varipole.paths._scaling`); needs limits.
    hold : {"auto", "sample", "midpoint"}
        What is held over each period (see :data:`HOLDS`); ``midpoint``
        makes the loop sampled (every ``dt`` without ``rate``) and needs a
        plant of the kinematic or dynamic model; ``auto`` is ``midpoint``
        where there is a rate and such a model (:meth:`holds_midpoint`).
    """

    rate: float | None = None
    delay: int = 0
    low_speed: str = "guard"
    v_min: float = V_MIN
    time_scaling: bool = False
    hold: str = "auto"

    def __post_init__(self) -> None:
        if self.rate is not None:
            rate = real(self.rate, "control.rate", positive=True)
            if rate < 1.0:
                raise ScenarioError("control.rate", f"must be at least 1 Hz; got {rate!r}.")
            object.__setattr__(self, "rate", rate)
        whole(self.delay, "control.delay", minimum=0, noun="whole number of samples")
        if self.delay and self.rate is None:
            raise ScenarioError("control.delay", "needs `control.rate` (a delay counts control samples).")
        if self.low_speed not in LOW_SPEED_POLICIES:
            raise ScenarioError(
                "control.low_speed", f"must be one of {', '.join(map(repr, LOW_SPEED_POLICIES))}; got {self.low_speed!r}."
            )
        object.__setattr__(self, "v_min", _positive("control", "v_min", self.v_min, optional=False))
        if not isinstance(self.time_scaling, bool):
            raise ScenarioError("control.time_scaling", f"must be true or false; got {self.time_scaling!r}.")
        if self.hold not in HOLDS:
            raise ScenarioError("control.hold", f"must be one of {', '.join(map(repr, HOLDS))}; got {self.hold!r}.")

    def holds_midpoint(self, model: str | None) -> bool:
        """Whether the law runs at the middle of each period, for a loop whose controller's model is ``model``.

        ``model``: ``"kinematic"``, ``"dynamic"`` or ``None`` (no model to
        predict with). ``hold = "auto"`` resolves here, and only here.
        """
        return self.hold == "midpoint" or (self.hold == "auto" and self.rate is not None and model is not None)

    @property
    def period(self) -> float | None:
        """Control period, s, or ``None`` for continuous control."""
        return None if self.rate is None else 1.0 / self.rate


@dataclass(frozen=True)
class SensorNoise:
    """Gaussian measurement noise, standard deviations in SI units.

    Parameters
    ----------
    x, y, theta : float
        On the measured pose (m, m, rad).
    v, omega : float
        On the measured speeds (m/s, rad/s; dynamic model).
    seed : int or None
        Seed of the generator; ``None`` draws one from the OS when noise is on
        (the run records the seed it used).
    """

    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0
    v: float = 0.0
    omega: float = 0.0
    seed: int | None = None

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "seed":
                continue
            value = getattr(self, f.name)
            object.__setattr__(self, f.name, real(value, f"sensors.{f.name}", nonnegative=True, high=MAX_MAGNITUDE))
        if self.seed is not None:
            whole(self.seed, "sensors.seed", minimum=0)

    @property
    def active(self) -> bool:
        """Whether any standard deviation is positive."""
        return any(getattr(self, k) > 0 for k in ("x", "y", "theta", "v", "omega"))

    def sigma(self, state_names: tuple[str, ...]) -> np.ndarray:
        """Standard deviations laid out as a plant state, shape ``(n,)``."""
        return np.array([getattr(self, k, 0.0) for k in state_names])


@dataclass(frozen=True)
class Limits:
    """Actuator limits; ``None`` means unlimited.

    Parameters
    ----------
    wheel_torque : float or None
        ``|tau_r|, |tau_l| <=`` this, N m (dynamic model).
    wheel_speed : float or None
        ``|ω_r|, |ω_l| <=`` this, rad/s (both models).
    linear_acceleration : float or None
        ``|v'| <=`` this, m/s^2.
    angular_acceleration : float or None
        ``|ω'| <=`` this, rad/s^2.
    """

    wheel_torque: float | None = None
    wheel_speed: float | None = None
    linear_acceleration: float | None = None
    angular_acceleration: float | None = None

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, _positive("limits", f.name, getattr(self, f.name)))

    @property
    def active(self) -> bool:
        """Whether any limit is set."""
        return any(getattr(self, f.name) is not None for f in fields(self))

    def as_array(self) -> np.ndarray:
        """``(wheel_torque, wheel_speed, linear_acceleration, angular_acceleration)``, ``inf`` if unset."""
        return np.array([math.inf if getattr(self, f.name) is None else getattr(self, f.name) for f in fields(self)])


@dataclass(frozen=True)
class Hardware:
    """Everything a real robot adds, as one bundle: what the sampled-data loop runs with.

    Parameters
    ----------
    control : ControlSettings
    sensors : SensorNoise
    limits : Limits
    robot : RobotParams or None
        The robot the controller believes in, with whose wheel geometry
        the limits are enforced (and a kinematic command is turned into
        wheel speeds); default ``RobotParams()``.
    """

    control: ControlSettings = ControlSettings()
    sensors: SensorNoise = SensorNoise()
    limits: Limits = Limits()
    robot: RobotParams | None = None

    def __post_init__(self) -> None:
        for name, kind in (("control", ControlSettings), ("sensors", SensorNoise), ("limits", Limits)):
            value = getattr(self, name)
            if not isinstance(value, kind):
                raise ScenarioError(name, f"must be a {kind.__name__}; got {type(value).__name__}.")
        if self.robot is None:
            object.__setattr__(self, "robot", RobotParams())
        elif not isinstance(self.robot, RobotParams):
            raise ScenarioError("robot", f"must be a RobotParams; got {type(self.robot).__name__}.")

    @property
    def sampled(self) -> bool:
        """Whether these settings need the sampled-data loop (a rate, noise, limits or ``hold = "midpoint"``)."""
        return (self.control.rate is not None or self.sensors.active or self.limits.active
                or self.control.hold == "midpoint")  # fmt: skip


def _wheel_scale(v, omega, anchor_v, anchor_w, r, b, w_max):
    """Largest ``λ in [0, 1]`` with wheel speeds of ``anchor + λ (cmd - anchor)`` within ``w_max``.

    The anchor must itself be within the limit; both wheel speeds are linear
    in ``λ``, so each gives one bound.
    """
    lam = np.ones(np.broadcast_shapes(np.shape(v), np.shape(anchor_v)))
    for sign in (1.0, -1.0):
        w_cmd = (v + sign * b * omega) / r
        w_anc = (anchor_v + sign * b * anchor_w) / r
        over = np.abs(w_cmd) > w_max
        with np.errstate(divide="ignore", invalid="ignore"):
            bound = (np.copysign(w_max, w_cmd) - w_anc) / (w_cmd - w_anc)
        lam = np.where(over, np.minimum(lam, np.clip(bound, 0.0, 1.0)), lam)
    return lam


def _into_wheel_limit(v, omega, r, b, w_max):
    """Scale ``(v, omega)`` towards zero until both wheel speeds are within ``w_max``."""
    k = np.maximum(np.abs(v + b * omega), np.abs(v - b * omega)) / (r * w_max)
    k = np.maximum(k, 1.0)
    return v / k, omega / k


def _clip_wheels(v, omega, r, b, w_max):
    """Clip each wheel speed to ``±w_max`` on its own (what a motor driver does)."""
    wr = np.clip((v + b * omega) / r, -w_max, w_max)
    wl = np.clip((v - b * omega) / r, -w_max, w_max)
    return 0.5 * r * (wr + wl), 0.5 * r * (wr - wl) / b


def apply_limits(
    limits: Limits,
    model: str,
    geometry,
    y: np.ndarray,
    u: np.ndarray,
    u_prev: np.ndarray,
    period: float,
) -> tuple[np.ndarray, np.ndarray]:
    """What the actuators apply for a command, and how far the command exceeded the limits.

    Kinematic model, ``u = (v, omega)``: the change from the previous applied
    command is limited to ``±a_max T`` and ``±α_max T``; then each wheel
    speed is clipped to its limit. If that clipping broke an acceleration
    limit, the command is instead moved back along the line towards the
    previous one until both wheels are within the limit, which keeps both
    kinds of limits (the previous command satisfies them).

    Dynamic model, ``u = (tau_r, tau_l)``: the accelerations the command means
    to the controller's model, ``ū = A + B tau``, are clipped to the
    acceleration limits; the wheel speeds predicted one period ahead, from
    ``v + T ū1`` and ``omega + T ū2``, are clipped to the wheel-speed limit
    (which wins over the acceleration limits); the torques follow from
    ``tau = B^{-1}(ū - A)`` and are scaled down together (keeping their ratio)
    to the torque limit. Wheel speeds are states here: with model mismatch
    they can overshoot the limit by the model error.

    Parameters
    ----------
    limits : Limits
    model : {"kinematic", "dynamic"}
    geometry : RobotParams
        Wheel radius and half track (and, for the dynamic model, the
        controller's model of the robot).
    y : ndarray, shape (..., n_plant_state)
        The measurement the command was computed from.
    u, u_prev : ndarray, shape (..., 2)
        Command and previously applied command.
    period : float
        Control period ``T``, s.

    Returns
    -------
    u_applied : ndarray, shape (..., 2)
    ratio : ndarray, shape (...)
        The command's largest demand relative to its limit (``> 1``: the
        command was saturated; 0 without limits).
    """
    u = np.asarray(u, dtype=float)
    u_prev = np.asarray(u_prev, dtype=float)
    y = np.asarray(y, dtype=float)
    r, b = geometry.wheel_radius, geometry.half_track
    tau_max, w_max, a_max, al_max = limits.as_array()
    ratio = np.zeros(np.broadcast_shapes(u.shape[:-1], y.shape[:-1], u_prev.shape[:-1]))
    with np.errstate(divide="ignore", invalid="ignore"):
        if model == "kinematic":
            v, w = u[..., 0], u[..., 1]
            pv, pw = u_prev[..., 0], u_prev[..., 1]
            scale = np.array([a_max * period, al_max * period])
            anchor_v, anchor_w = (pv, pw) if np.isfinite(scale).any() else (0.0 * v, 0.0 * w)
            dv, dw = v - pv, w - pw
            ratio = np.maximum(ratio, np.maximum(np.abs(dv) / scale[0], np.abs(dw) / scale[1]))
            v, w = pv + np.clip(dv, -scale[0], scale[0]), pw + np.clip(dw, -scale[1], scale[1])
            if np.isfinite(w_max):
                wheel = np.maximum(np.abs(u[..., 0] + b * u[..., 1]), np.abs(u[..., 0] - b * u[..., 1])) / r
                ratio = np.maximum(ratio, wheel / w_max)
                cv, cw = _clip_wheels(v, w, r, b, w_max)
                tol = 1e-12 * (1.0 + scale)
                broke = (np.abs(cv - pv) > scale[0] + tol[0]) | (np.abs(cw - pw) > scale[1] + tol[1])
                anchor_v, anchor_w = _into_wheel_limit(anchor_v, anchor_w, r, b, w_max)
                lam = _wheel_scale(v, w, anchor_v, anchor_w, r, b, w_max)
                v = np.where(broke, anchor_v + lam * (v - anchor_v), cv)
                w = np.where(broke, anchor_w + lam * (w - anchor_w), cw)
            return np.stack([v, w], axis=-1), ratio
        if model != "dynamic":
            raise ScenarioError("model", f"must be 'kinematic' or 'dynamic'; got {model!r}.")
        vel, omega = y[..., 3], y[..., 4]
        ubar = geometry.accelerations(vel, omega, u)
        a1, a2 = ubar[..., 0], ubar[..., 1]
        ratio = np.maximum(ratio, np.maximum(np.abs(a1) / a_max, np.abs(a2) / al_max))
        a1, a2 = np.clip(a1, -a_max, a_max), np.clip(a2, -al_max, al_max)
        if np.isfinite(w_max):
            nv, nw = vel + period * a1, omega + period * a2
            wheel = np.maximum(np.abs(nv + b * nw), np.abs(nv - b * nw)) / r
            ratio = np.maximum(ratio, wheel / w_max)
            cv, cw = _clip_wheels(nv, nw, r, b, w_max)
            a1, a2 = (cv - vel) / period, (cw - omega) / period
        tau = geometry.torques(vel, omega, np.stack([a1, a2], axis=-1))
        if np.isfinite(tau_max):
            peak = np.abs(tau).max(axis=-1)
            ratio = np.maximum(ratio, peak / tau_max)
            tau = tau / np.maximum(peak / tau_max, 1.0)[..., None]
        return tau, ratio
