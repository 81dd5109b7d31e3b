"""``varipole ros control``: the scenario's controller as a ROS 2 node over DDS.

For each odometry message (``nav_msgs/msg/Odometry``) the node computes one
command at the message's header stamp and publishes it at once: a
``Twist`` (or ``TwistStamped``) for the kinematic law, the wheel efforts as
``Float64MultiArray`` for the dynamic law. The command is what varipole's
sampled-data loop (:class:`varipole._sampled.DigitalController`, the one
``simulate`` runs) computes from the same measurement: the scenario's law,
poles, low-speed policy and actuator limits, the internal state integrated
between samples and synced to the applied command. So a robot that integrates
the commands like ``simulate`` does tracks exactly as ``simulate`` says
(``varipole ros sim --lockstep``).

It also publishes the desired path once (``/plan``, transient local), and each
cycle the desired pose (``/varipole/reference``) and the tracking error
(``/varipole/error``: ``x - x_d``, ``y - y_d``, distance). A watchdog sends
one zero command when odometry stops for ``timeout``; non-finite and
out-of-order odometry is dropped and counted (a copy of the message just
answered is ignored); at the end of the scenario, on
SIGINT or SIGTERM the node sends a zero command and returns its summary.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, replace
from typing import Any, Callable, cast

import numpy as np

from .._errors import SimulationError, VaripoleError
from .._kernels import heading
from .._numbers import real
from .._sampled import DigitalController
from ..controllers import Controller
from ..hardware import Hardware, SensorNoise
from ..poles import LimitAwarePoles, PoleScale
from ..spectral import check_stability
from . import messages as msg
from ._node import NodeOptions, Wire, percentiles_ms, scenario_for, settle_garbage, stop_on_signals
from .wire import Participant

__all__ = ["LivePoleScale", "with_live_poles", "LiveLaw", "ControlSummary", "ControllerNode"]

#: Reference rows computed ahead on the control grid at most (beyond, each sample computes its own).
MAX_GRID_ROWS = 1_000_000
#: A stamp within this of a grid time uses the grid's precomputed reference row, s.
ON_GRID = 1e-9


class _OneRobot:
    """The controller for one robot, quick per sample; every other attribute is the wrapped controller's.

    The time-only part is looked up on the control grid, computed ahead in
    one call (``count`` rows; 0 for a stateful reference such as limit-aware
    poles, computed as the samples come, like times off the grid). The law
    runs the controller's component kernel on Python floats, as ``simulate``'s
    loop does for one robot (numpy's per-call overhead is most of a sample's
    cost otherwise).
    """

    def __init__(self, inner: Any, t0: float, period: float, count: int) -> None:
        self.inner, self.t0, self.period = inner, t0, period
        self.rows = inner.reference(t0 + np.arange(count) * period).tolist() if count else []

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def reference(self, t: Any) -> Any:
        if np.ndim(t) == 0 and self.rows:
            k = round((float(t) - self.t0) / self.period)
            if 0 <= k < len(self.rows) and abs(self.t0 + k * self.period - float(t)) <= ON_GRID:
                return np.array(self.rows[k])
        return self.inner.reference(t)

    def law(self, ref: np.ndarray, y: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        kernel = self.inner.kernel
        if kernel is None or np.ndim(y) != 1:
            return self.inner.law(ref, y, c)
        yc = tuple(y.tolist())
        with np.errstate(divide="ignore", invalid="ignore"):
            u, c_dot, _ = kernel(self.inner.kernel_params, tuple(ref.tolist()), yc, tuple(c.tolist()), heading(yc))
        return np.array(u, dtype=float), np.array(c_dot, dtype=float)


class LivePoleScale(PoleScale):
    """A :class:`~varipole.poles.PoleScale` whose factor also follows a request that may change at any time.

    The request ``r`` (``/varipole/pole_scale``) becomes the filter's target:
    ``σ`` heads for ``r`` through the same critically damped third-order
    filter the limit-aware poles use, so ``σ ρ`` keeps exact, continuous
    derivatives up to order 2 while it moves. With ``limit_aware`` the
    limit-aware rule still slows the poles, relative to the request (the
    target is ``r`` times the rule's target for ``σ / r``).
    """

    def __init__(self, *, min_scale: float = 0.2, bandwidth: float = 4.0, margin: float = 0.9,
                 limit_aware: bool = False) -> None:  # fmt: skip
        super().__init__(min_scale=min_scale, bandwidth=bandwidth, margin=margin)
        self.limit_aware, self.request = limit_aware, 1.0

    def target(self, ratio: Any) -> np.ndarray:
        if not self.limit_aware:
            return np.full(self.state.shape[:-1], self.request)
        state, r = self.state, self.request
        self.state = state / r  # the rule on the factor relative to the request (only σ is read)
        try:
            return r * super().target(ratio)
        finally:
            self.state = state

    def schedule(self, nominal: Any, request: float) -> LimitAwarePoles:
        """``request`` times ``nominal``, constant in time: the schedule a request heads for."""
        constant = PoleScale(min_scale=self.min_scale, bandwidth=self.bandwidth, margin=self.margin)
        constant.state[..., 0] = request
        return LimitAwarePoles(nominal, constant)


#: Largest pole scale a request may ask for (faster poles ask for larger commands).
MAX_POLE_SCALE = 10.0


def with_live_poles(scenario: Any) -> tuple[Any, LivePoleScale]:
    """The scenario with both axes' PD-eigenvalues times a shared :class:`LivePoleScale`; and that scale.

    Limit-aware poles keep their nominal schedule and filter settings, and
    their rule (``limit_aware``).
    """
    px, py = scenario.poles_x, scenario.poles_y
    old = getattr(px, "scale", None)
    if old is not None:
        live = LivePoleScale(min_scale=old.min_scale, bandwidth=old.bandwidth, margin=old.margin, limit_aware=True)
        nx, ny = px.nominal, py.nominal
    else:
        live, nx, ny = LivePoleScale(), px, py
    new_x = LimitAwarePoles(nx, live)
    new_y = new_x if py is px else LimitAwarePoles(ny, live)
    return replace(scenario, poles_x=new_x, poles_y=new_y), live


class LiveLaw:
    """The scenario's sampled-data controller, one sample at a time at the times the samples come.

    Parameters
    ----------
    scenario : Scenario
        With ``control.rate`` set (see :func:`varipole.ros._node.scenario_for`).
    t0 : float
        Time of the first sample, s.

    Notes
    -----
    The measurement is the odometry as received: delay and noise are the
    robot's (or the simulated robot's), so the loop is built without them.
    """

    def __init__(self, scenario: Any, *, t0: float = 0.0) -> None:
        try:  # with numba loaded the time-only part of one sample is compiled: ~0.04 ms instead of ~0.7 ms
            from .. import _jit  # noqa: F401
        except ImportError:
            pass
        controller = scenario.controller()
        period = scenario.control.period
        step = period / 2 if scenario.control.holds_midpoint(scenario.model) else period  # the law also runs mid-period
        count = 0  # a stateful reference (limit-aware poles) depends on the run
        if controller.adaptation is None:  # the time-only part does not: ahead, on the grid
            count = min(MAX_GRID_ROWS, int(math.ceil(scenario.duration / step)) + 1)
        one = cast(Controller, _OneRobot(controller, t0, step, count))  # forwards every other attribute to it
        _, c0 = scenario.initial_state()
        self.digital = DigitalController(
            one, c0, batch=(), state_names=scenario.plant().state_names, n_ctrl=1, t0=t0, period=period,
            hardware=Hardware(replace(scenario.control, delay=0), SensorNoise(), scenario.limits, scenario.robot),
            model=scenario.model,
        )  # fmt: skip
        self.time = float(t0)
        self.model = scenario.model

    def step(self, t: float, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(u, reference row)``: the command applied from time ``t`` for measurement ``y``.

        ``t`` must not precede the previous sample. Raises
        :class:`~varipole.SimulationError` as ``simulate`` would (speed below
        ``control.v_min`` under the ``error`` policy, a non-finite command).
        """
        u, ref = self.digital.sample_at(t, y)
        self.time = t
        return u, ref


@dataclass(frozen=True)
class ControlSummary:
    """What a controller node did.

    Attributes
    ----------
    cycles : int
        Commands computed from odometry.
    dropped : int
        Odometry messages dropped (non-finite, out of order).
    out_of_order : int
        Of those, the ones stamped no later than the message before.
    max_error, rms_error : float
        Of the distance to the desired point over the cycles, m.
    latency_median_ms, latency_p99_ms : float
        From the odometry's source timestamp to the command written, ms.
    watchdog : int
        Zero commands sent by the watchdog.
    reason : str
        Why it stopped: ``"end of scenario"``, ``"SIGINT"``, ``"SIGTERM"``, an error.
    """

    cycles: int
    dropped: int
    out_of_order: int
    max_error: float
    rms_error: float
    latency_median_ms: float
    latency_p99_ms: float
    watchdog: int
    reason: str

    def line(self) -> str:
        """The one-line summary the command prints."""
        return (f"varipole ros control: {self.reason}: {self.cycles} cycles, {self.dropped} dropped, "
                f"watchdog {self.watchdog}, max |e| {self.max_error:.6e} m, rms |e| {self.rms_error:.6e} m, "
                f"latency median {self.latency_median_ms:.3f} ms p99 {self.latency_p99_ms:.3f} ms; "
                f"{self.out_of_order} of the dropped out of order")  # fmt: skip


class ControllerNode:
    """The controller node (see the module's description).

    Parameters
    ----------
    scenario : Scenario
    options : NodeOptions
    start_time : float
        Time of the first odometry message, s (the scenario's clock).
    live_poles : bool
        Subscribe to ``/varipole/pole_scale`` (``std_msgs/msg/Float64``): each
        message asks for the PD-eigenvalues times that factor, reached through
        the limit-aware filter; the stability verdict of the new schedule is
        logged. The time-only part is then computed at every sample (the
        poles depend on the run), which costs latency.
    log : callable
        Where notices go (one line each); default standard error.
    """

    def __init__(self, scenario: Any, options: NodeOptions = NodeOptions(), *, start_time: float = 0.0,
                 live_poles: bool = False, log: Callable[[str], None] | None = None) -> None:  # fmt: skip
        self.scenario, self.period = scenario_for(scenario, options)
        self.nominal = (self.scenario.poles_x, self.scenario.poles_y)
        self.live = None
        if live_poles:
            self.scenario, self.live = with_live_poles(self.scenario)
            self.nominal = (self.scenario.poles_x.nominal, self.scenario.poles_y.nominal)
        self.options = options
        self.start_time = real(start_time, "--start-time")
        self.log = log or (lambda text: print(f"varipole: {text}", file=sys.stderr, flush=True))
        self.law = LiveLaw(self.scenario, t0=self.start_time)
        self.wire = Wire(self.scenario.model, options)
        topics = options.topics
        self.node = Participant(options.domain)
        self.odom = self.node.reader(topics.odom, msg.Odometry, "odometry", field="--odom-topic")
        self.cmd = self.node.writer(self.wire.topic, self.wire.cls, field="--cmd-topic")
        self.plan = self.node.writer(topics.plan, msg.Path, "latched")
        self.reference = self.node.writer(topics.reference, msg.PoseStamped)
        self.error = self.node.writer(topics.error, msg.Vector3Stamped)
        self.scale_reader = self.node.reader(topics.pole_scale, msg.Float64) if live_poles else None
        self._first_ns: int | None = None
        self._last_ns: int | None = None
        self._errors: list[float] = []
        self._latency: list[int] = []
        self.dropped = self.out_of_order = self.watchdog = 0

    # --- the cycle --------------------------------------------------------------

    def _measurement(self, odom: Any) -> np.ndarray | None:
        """The plant state the message gives, or ``None`` when a field it is read from is not finite."""
        p, q = odom.pose.pose, odom.pose.pose.orientation
        fields = [p.position.x, p.position.y, q.x, q.y, q.z, q.w]
        if self.scenario.model == "dynamic":
            fields += [odom.twist.twist.linear.x, odom.twist.twist.angular.z]
        if not all(math.isfinite(v) for v in fields) or q.z * q.z + q.w * q.w == 0.0:
            return None
        return np.array(fields[:2] + [msg.yaw(q)] + fields[6:], dtype=float)

    def _take(self, odom: Any, source_ns: int) -> bool:
        """One odometry message: publish its command; ``True`` once the scenario is over."""
        ns = msg.stamp_ns(odom.header.stamp)
        if ns == self._last_ns:  # a copy of the message just answered (sent again): not news
            return False
        y = self._measurement(odom)
        if y is None or (self._last_ns is not None and ns <= self._last_ns):
            self.dropped += 1
            self.out_of_order += y is not None
            return False
        if self._first_ns is None:
            self._first_ns = ns
        t = self.start_time + (ns - self._first_ns) * 1e-9
        if t >= self.start_time + self.scenario.duration - ON_GRID:
            return True
        self._last_ns = ns
        u, ref = self.law.step(t, y)
        self.cmd.write(self.wire.encode(u, ns))
        self._latency.append(time.time_ns() - source_ns)
        self._publish_reference(ns, y, ref)
        return False

    def _publish_reference(self, ns: int, y: np.ndarray, ref: np.ndarray) -> None:
        xd, yd, dxd, dyd = (float(v) for v in ref[:4])
        e1, e2 = float(y[0]) - xd, float(y[1]) - yd
        distance = math.hypot(e1, e2)
        self._errors.append(distance)
        header = msg.Header(stamp=msg.to_stamp(ns), frame_id=self.options.frame)
        self.reference.write(msg.PoseStamped(header=header, pose=msg.pose(xd, yd, math.atan2(dyd, dxd))))
        self.error.write(msg.Vector3Stamped(header=header, vector=msg.Vector3(e1, e2, distance)))

    def request_scale(self, value: float) -> None:
        """Head for the PD-eigenvalues times ``value``; log the stability verdict of that schedule."""
        if self.live is None:
            self.log(f"ignored pole scale {value!r}: the node runs without live poles (--live-poles)")
            return
        try:
            r = real(value, self.options.topics.pole_scale, positive=True, high=MAX_POLE_SCALE)
        except VaripoleError as exc:
            self.log(f"ignored: {exc}")
            return
        self.live.request = r
        t0, t1 = self.law.time, self.start_time + self.scenario.duration
        verdicts = []
        for axis, nominal in zip("xy", self.nominal):
            if t1 > t0:
                verdicts.append(f"poles.{axis}: {check_stability(self.live.schedule(nominal, r), t0, t1).verdict()}")
        self.log(f"pole scale {r:g} requested at t = {t0:.6g} s" + "".join(f"; {v}" for v in verdicts))

    def zero(self) -> None:
        """Publish a zero command (stamped now, for ``TwistStamped``)."""
        self.cmd.write(self.wire.encode((0.0, 0.0), time.time_ns()))

    def publish_plan(self, points: int = 1001) -> None:
        """The desired path, once (transient local: late subscribers get it too)."""
        sc = self.scenario
        t = self.start_time + np.linspace(0.0, sc.duration, points)
        z, dz = sc.trajectory(t), sc.trajectory(t, order=1)
        base = time.time_ns()
        header = msg.Header(stamp=msg.to_stamp(base), frame_id=self.options.frame)
        poses = [msg.PoseStamped(header=msg.Header(stamp=msg.to_stamp(base + round((ti - t[0]) * 1e9)),
                                                   frame_id=self.options.frame),
                                 pose=msg.pose(p[0], p[1], math.atan2(d[1], d[0])))
                 for ti, p, d in zip(t.tolist(), z.tolist(), dz.tolist())]  # fmt: skip
        self.plan.write(msg.Path(header=header, poses=poses))

    # --- the loop ---------------------------------------------------------------

    def run(self, *, max_wall: float | None = None) -> ControlSummary:
        """Serve odometry until the scenario ends, a signal or an error; return the summary.

        A zero command is published on the way out, whatever the cause.
        ``max_wall`` bounds the wall time, s (tests).

        Raises
        ------
        SimulationError
            The law failed (speed below ``v_min`` under the ``error`` policy,
            a non-finite command); the zero command was sent.
        """
        settle_garbage()
        self.publish_plan()
        self.log(f"controller node on domain {self.options.domain}: {self.scenario.name} "
                 f"({self.scenario.model}), odometry on {self.options.topics.odom}, commands on {self.wire.topic}")  # fmt: skip
        reason, failure = "end of scenario", None
        end = None if max_wall is None else time.monotonic() + max_wall
        last_seen = None  # monotonic time of the last odometry; the watchdog is armed by the first
        zeroed = False
        try:
            with stop_on_signals() as stop:
                done = False
                while not done:
                    now = time.monotonic()
                    if stop.is_set():
                        reason = stop.signum  # type: ignore[attr-defined]
                        break
                    if end is not None and now > end:
                        reason = "wall-time limit"
                        break
                    wait = 0.1 if last_seen is None or zeroed else min(0.1, last_seen + self.options.timeout - now)
                    self.node.wait(wait)
                    for sample in self.odom.take(64):
                        if not sample.sample_info.valid_data:
                            continue
                        last_seen, zeroed = time.monotonic(), False
                        if self._take(sample, sample.sample_info.source_timestamp):
                            done = True
                            break
                    if self.scale_reader is not None:
                        for sample in self.scale_reader.take(8):
                            if sample.sample_info.valid_data:
                                self.request_scale(sample.data)
                    if last_seen is not None and not zeroed and time.monotonic() - last_seen > self.options.timeout:
                        self.zero()
                        self.watchdog += 1
                        zeroed = True
                        self.log(f"watchdog: no odometry on {self.options.topics.odom} for "
                                 f"{self.options.timeout:g} s; published a zero command")  # fmt: skip
        except VaripoleError as exc:
            failure, reason = exc, "failed"
        finally:
            self.zero()
            self.cmd.wait_for_acks(_acks())
        summary = self._summary(reason)
        if failure is not None:
            raise SimulationError(f"{failure} ({summary.line()})") from failure
        return summary

    def _summary(self, reason: str) -> ControlSummary:
        errors = np.asarray(self._errors)
        median, p99 = percentiles_ms(self._latency)
        return ControlSummary(
            cycles=len(self._errors), dropped=self.dropped, out_of_order=self.out_of_order,
            max_error=float(errors.max()) if errors.size else math.nan,
            rms_error=float(np.sqrt(np.mean(errors**2))) if errors.size else math.nan,
            latency_median_ms=median, latency_p99_ms=p99, watchdog=self.watchdog, reason=reason,
        )  # fmt: skip


def _acks():
    from cyclonedds.util import duration

    return duration(seconds=1)
