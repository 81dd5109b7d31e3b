"""``varipole ros sim``: the scenario's robot as a ROS 2 node, for tests and trying a scenario without hardware.

The node integrates the scenario's plant (the kinematic or dynamic model, with
the ``[plant]`` mismatch) exactly as ``simulate``'s sampled-data loop does
(fixed-step RK4 at ``dt``, the command held over each control period), or
steps its MuJoCo body (``plant = "mujoco"``) as ``simulate_mujoco`` does, and at
every control instant publishes the measurement (``[sensors]`` noise from the
scenario's seed, ``control.delay`` samples old) as ``nav_msgs/msg/Odometry``
(frames ``odom`` -> ``base_link``, REP-105; the covariance from
``[sensors]``) and the same pose on ``/tf``.

It applies the last command received, and zero when none came for its own
``timeout``. In real time it ticks at the control rate; with ``lockstep`` it
steps only when the command for the last odometry has arrived, so a run is
deterministic and as fast as the two processes can talk. At the end it
publishes the final odometry (which ends the controller node) and returns
what it recorded.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._errors import ScenarioError, SimulationError
from .._grid import TimeGrid
from .._sampled import Measurement, ModelStepper, Stepper, resolve_seed, sensor_noise
from . import messages as msg
from ._node import NodeOptions, Wire, percentiles_ms, scenario_for, settle_garbage, stop_on_signals
from .wire import Participant, matched

__all__ = ["SimResult", "SimNode"]

#: Lockstep (and the first odometry): sent again after this long without its command, s (a best-effort
#: reader may lose it; the controller ignores a copy of the odometry it answered last).
RESEND = 0.1
#: Copies of the final odometry sent (the controller ends on the first it gets; it drops the others).
FINAL_COPIES = 3


@dataclass(frozen=True)
class SimResult:
    """What the simulated robot did.

    Attributes
    ----------
    t : ndarray, shape (K + 1,)
        Control instants and the end time, s (the scenario's clock).
    y : ndarray, shape (K + 1, n_plant_state)
        True plant state at those times.
    u : ndarray, shape (K, n_input)
        Command applied over each period.
    error : ndarray, shape (K + 1, 2)
        True tracking error ``(x - x_d, y - y_d)``, m.
    missed : int
        Periods without a new command (lockstep: none within ``timeout``).
    late : int
        Real time only: ticks that started more than a period late.
    latency_ns : tuple of int
        Odometry written -> its command received, per cycle, ns.
    seed : int or None
        Seed of the measurement noise.
    reason : str
        ``"end of scenario"``, ``"SIGINT"`` or ``"SIGTERM"``.
    """

    t: np.ndarray
    y: np.ndarray
    u: np.ndarray
    error: np.ndarray
    missed: int
    late: int
    latency_ns: tuple[int, ...]
    seed: int | None
    reason: str

    def line(self) -> str:
        """The one-line summary the command prints."""
        d = np.hypot(self.error[:, 0], self.error[:, 1])
        median, p99 = percentiles_ms(list(self.latency_ns))
        return (f"varipole ros sim: {self.reason}: {len(self.u)} cycles, {self.missed} missed, {self.late} late, "
                f"max |e| {d.max():.6e} m, rms |e| {np.sqrt(np.mean(d**2)):.6e} m, "
                f"round trip median {median:.3f} ms p99 {p99:.3f} ms, seed {self.seed}")  # fmt: skip


class _Plant:
    """The scenario's plant (the model, or the MuJoCo body) as the one sampled-data loop steps it.

    The same :class:`~varipole._sampled.Stepper` that :func:`varipole.simulate`
    drives: RK4 at ``dt`` on the model, or the body's physics, the command held.
    """

    def __init__(self, scenario: Any) -> None:
        y0, _ = scenario.initial_state()
        self.dt = scenario.dt
        if scenario.plant_kind == "mujoco":
            from ..mujoco_plant import scenario_plant

            self.stepper: Stepper = scenario_plant(scenario).stepper(y0, batch=(), dt=scenario.dt)
        else:
            self.stepper = ModelStepper(scenario.plant(), y0, ())

    def state(self) -> np.ndarray:
        y = self.stepper.state()
        if self.stepper.diverged() or not np.all(np.isfinite(y)):
            raise SimulationError(f"{self.stepper.what} became non-finite")
        return y

    def run(self, u: tuple[float, float], steps: int) -> None:
        self.stepper.hold(np.asarray(u, dtype=float))
        for _ in range(steps):
            self.stepper.step(self.dt)


class SimNode:
    """The simulated robot node (see the module's description).

    Parameters
    ----------
    scenario : Scenario
    options : NodeOptions
    lockstep : bool
        Step when the command for the last odometry arrived, not by the clock.
    wait : float
        How long to wait for the controller (a reader of the odometry and a
        writer of the commands) before the first tick, s.
    """

    def __init__(self, scenario: Any, options: NodeOptions = NodeOptions(), *, lockstep: bool = False,
                 wait: float = 30.0) -> None:  # fmt: skip
        self.scenario, self.period = scenario_for(scenario, options)
        self.options, self.lockstep, self.wait = options, lockstep, wait
        sc = self.scenario
        if sc.plant_kind not in ("model", "mujoco"):
            raise ScenarioError("plant", f"must be 'model' or 'mujoco' for the simulated robot; got {sc.plant_kind!r}.")
        self.plant = _Plant(sc)
        grid = TimeGrid(sc.duration, sc.dt, sc.dt, self.period)
        self.sub, self.steps, self.n_ctrl = grid.sub, grid.steps, grid.control_samples
        self.seed = resolve_seed(sc.sensors)
        # the odometry is what the controller would measure; one sample more: the final odometry
        noise = sensor_noise(sc.sensors, sc.plant().state_names, self.n_ctrl + 1, seed=self.seed)
        self._measure = Measurement(sc.control.delay, noise)
        self.wire = Wire(sc.model, options)
        self.node = Participant(options.domain)
        self.odom = self.node.writer(options.topics.odom, msg.Odometry, field="--odom-topic")
        self.tf = self.node.writer(options.topics.tf, msg.TFMessage)
        # lockstep needs every command: a reliable reader; in real time also best-effort writers are taken
        self.cmd = self.node.reader(self.wire.topic, self.wire.cls, "default" if lockstep else "odometry",
                                    field="--cmd-topic")  # fmt: skip

    # --- the robot --------------------------------------------------------------

    def _covariance(self, a: str, b: str) -> list[float]:
        cov = [0.0] * 36
        cov[0], cov[35] = getattr(self.scenario.sensors, a) ** 2, getattr(self.scenario.sensors, b) ** 2
        if a == "x":
            cov[7] = self.scenario.sensors.y ** 2
        return cov

    def _publish(self, ns: int, meas: np.ndarray, u: tuple[float, float]) -> None:
        """The odometry of measurement ``meas``; its twist is the body's, or for the unicycle the command ``u``."""
        x, y, theta = (float(v) for v in meas[:3])
        v, w = (float(meas[3]), float(meas[4])) if len(meas) > 3 else u
        header = msg.Header(stamp=msg.to_stamp(ns), frame_id=self.options.frame)
        pose = msg.pose(x, y, theta)
        self.odom.write(msg.Odometry(
            header=header, child_frame_id=self.options.child_frame,
            pose=msg.PoseWithCovariance(pose=pose, covariance=self._covariance("x", "theta")),
            twist=msg.TwistWithCovariance(twist=msg.Twist(linear=msg.Vector3(v, 0.0, 0.0),
                                                          angular=msg.Vector3(0.0, 0.0, w)),
                                          covariance=self._covariance("v", "omega")),
        ))  # fmt: skip

    def _publish_tf(self, ns: int, meas: np.ndarray) -> None:
        """The odometry's pose on ``/tf`` (after the command came: out of the controller's way)."""
        header = msg.Header(stamp=msg.to_stamp(ns), frame_id=self.options.frame)
        transform = msg.Transform(translation=msg.Vector3(float(meas[0]), float(meas[1]), 0.0),
                                  rotation=msg.quaternion(float(meas[2])))  # fmt: skip
        self.tf.write(msg.TFMessage(transforms=[
            msg.TransformStamped(header=header, child_frame_id=self.options.child_frame, transform=transform)]))

    def _commands(self) -> list[tuple[float, float]]:
        out = []
        for sample in self.cmd.take(64):
            if sample.sample_info.valid_data:
                u = self.wire.decode(sample)
                if u is not None:
                    out.append(u)
        return out

    def _await_controller(self, stop: Any) -> None:
        end = time.monotonic() + self.wait
        while not (matched(self.odom) and matched(self.cmd)):
            if stop.is_set():
                return
            if time.monotonic() > end:
                raise SimulationError(f"no controller appeared within {self.wait:g} s: nobody reads "
                                      f"{self.options.topics.odom} and writes {self.wire.topic} on domain "
                                      f"{self.options.domain}")  # fmt: skip
            time.sleep(0.01)
        time.sleep(0.05)  # let the controller's side match too

    # --- the loop ---------------------------------------------------------------

    def run(self) -> SimResult:
        """Run the scenario; return the record (also on SIGINT or SIGTERM, cut there)."""
        settle_garbage()
        sc, period_ns = self.scenario, round(self.period * 1e9)
        u, last_cmd = (0.0, 0.0), None
        ts, ys, us, latency = [], [], [], []
        missed = late = 0
        reason = "end of scenario"
        with stop_on_signals() as stop:
            self._await_controller(stop)
            base_ns, start = time.time_ns(), time.monotonic()
            self._commands()  # nothing before the first odometry counts
            for k in range(self.n_ctrl):
                if stop.is_set():
                    reason = stop.signum  # type: ignore[attr-defined]
                    break
                y = self.plant.state()
                ts.append(k * self.period)
                ys.append(y)
                sent = time.perf_counter_ns()
                meas = self._measure(k, y)
                self._publish(base_ns + k * period_ns, meas, u)
                # the first odometry is a handshake: sent again until its command comes (a reader that has not
                # matched this writer yet drops it), and the real-time clock starts then
                step_locked = self.lockstep or k == 0
                got: list[tuple[float, float]] = []
                tick_end = start + (k + 1) * self.period
                deadline = time.monotonic() + (self.wait if k == 0 else self.options.timeout)
                deadline = deadline if step_locked else tick_end
                resend = time.monotonic() + RESEND
                while (not got or not step_locked) and time.monotonic() < deadline and not stop.is_set():
                    if step_locked and time.monotonic() > resend:  # lost on the way (best effort, discovery)
                        self._publish(base_ns + k * period_ns, meas, u)
                        resend = time.monotonic() + RESEND
                    self.node.wait(min(deadline, resend) - time.monotonic())
                    new = self._commands()
                    if new and not got:
                        latency.append(time.perf_counter_ns() - sent)
                    got += new
                if k == 0:
                    if not got and not stop.is_set():
                        raise SimulationError(f"the controller answered no odometry within {self.wait:g} s")
                    start = time.monotonic() - self.period  # the real-time ticks count from the answer
                self._publish_tf(base_ns + k * period_ns, meas)
                if got:
                    u, last_cmd = got[-1], time.monotonic()
                else:
                    missed += 1
                    if last_cmd is None or time.monotonic() - last_cmd > self.options.timeout:
                        u = (0.0, 0.0)
                if not self.lockstep and time.monotonic() > tick_end + self.period:
                    late += 1
                us.append(u)
                self.plant.run(u, min(self.sub, self.steps - k * self.sub))
            else:
                y = self.plant.state()
                ts.append(sc.duration)
                ys.append(y)
                final = self._measure(self.n_ctrl, y)
                for _ in range(FINAL_COPIES):  # the last odometry ends the controller: a best-effort reader may lose one
                    self._publish(base_ns + round(sc.duration * 1e9), final, u)
                    time.sleep(0.02)
                self._publish_tf(base_ns + round(sc.duration * 1e9), final)
                self.odom.wait_for_acks(_acks())
        t, yy = np.array(ts), np.array(ys)
        error = yy[:, :2] - sc.trajectory(t)
        return SimResult(t=t, y=yy, u=np.array(us).reshape(-1, 2), error=error, missed=missed, late=late,
                         latency_ns=tuple(latency), seed=self.seed, reason=reason)  # fmt: skip


def _acks():
    from cyclonedds.util import duration

    return duration(seconds=1)
