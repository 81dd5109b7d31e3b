"""What the controller node and the simulated robot node share: options, commands on the wire, signals."""

from __future__ import annotations

import contextlib
import math
import signal
import threading
from dataclasses import dataclass, replace
from typing import Any, Iterator

import numpy as np

from .._errors import ScenarioError
from .._numbers import real
from . import messages as msg

__all__ = [
    "Topics", "NodeOptions", "wheel_order", "scenario_for", "Wire", "stop_on_signals", "settle_garbage", "percentiles_ms",
]  # fmt: skip


@dataclass(frozen=True)
class Topics:
    """The ROS 2 topic names of the nodes (remap any of them with the command-line options)."""

    odom: str = "/odom"
    cmd: str = "/cmd_vel"
    effort: str = "/effort_controller/commands"
    plan: str = "/plan"
    reference: str = "/varipole/reference"
    error: str = "/varipole/error"
    pole_scale: str = "/varipole/pole_scale"
    tf: str = "/tf"


@dataclass(frozen=True)
class NodeOptions:
    """Settings both nodes share.

    Parameters
    ----------
    domain : int
        DDS domain (``--domain`` or ``ROS_DOMAIN_ID``).
    topics : Topics
    stamped : bool
        Kinematic commands as ``TwistStamped`` instead of ``Twist``.
    wheel_order : tuple of str
        Order of the wheel efforts in ``Float64MultiArray``, ``("left", "right")`` by default.
    timeout : float
        Watchdog, s: no input for this long means a zero command.
    rate : float or None
        Control rate, Hz; default the scenario's ``control.rate``, else 50 Hz.
    duration : float or None
        Run this long instead of the scenario's duration, s.
    frame, child_frame : str
        REP-105 frames of the odometry: ``odom`` and ``base_link``.
    """

    domain: int = 0
    topics: Topics = Topics()
    stamped: bool = False
    wheel_order: tuple[str, str] = ("left", "right")
    timeout: float = 0.5
    rate: float | None = None
    duration: float | None = None
    frame: str = "odom"
    child_frame: str = "base_link"

    def __post_init__(self) -> None:
        object.__setattr__(self, "timeout", real(self.timeout, "--timeout", positive=True))
        if self.rate is not None:
            object.__setattr__(self, "rate", real(self.rate, "--rate", positive=True, low=1.0, high=1e4, unit=" Hz"))
        if self.duration is not None:
            object.__setattr__(self, "duration", real(self.duration, "--duration", positive=True, high=1e6))
        if sorted(self.wheel_order) != ["left", "right"]:
            raise ScenarioError("--wheel-order", f"must be left,right or right,left; got {','.join(self.wheel_order)!r}.")


def wheel_order(text: str) -> tuple[str, str]:
    """``"left,right"`` -> ``("left", "right")`` (checked by :class:`NodeOptions`)."""
    return tuple(part.strip() for part in text.split(","))  # type: ignore[return-value]


def scenario_for(scenario: Any, options: NodeOptions) -> tuple[Any, float]:
    """``(scenario, period)``: the scenario as the nodes run it, at their control rate.

    The rate is ``options.rate``, else the scenario's ``control.rate``, else
    50 Hz; the scenario's duration is ``options.duration`` when given.
    """
    from .._grid import control_grid

    rate = options.rate or scenario.control.rate or 50.0
    period, _ = control_grid(1.0 / rate, scenario.dt)
    control = replace(scenario.control, rate=rate)
    duration = options.duration if options.duration is not None else scenario.duration
    return replace(scenario, control=control, duration=duration), period


class Wire:
    """Commands in the wire form of one model: ``Twist``/``TwistStamped`` or wheel efforts.

    ``u`` is varipole's input: ``(v, omega)`` for the kinematic model,
    ``(tau_r, tau_l)`` for the dynamic one.
    """

    def __init__(self, model: str, options: NodeOptions) -> None:
        self.model, self.options = model, options
        self.kinematic = model == "kinematic"
        if self.kinematic:
            self.topic, self.cls = options.topics.cmd, msg.TwistStamped if options.stamped else msg.Twist
        else:
            self.topic, self.cls = options.topics.effort, msg.Float64MultiArray
        self._left_first = options.wheel_order[0] == "left"

    def encode(self, u: Any, stamp_ns: int = 0) -> Any:
        """The message of command ``u`` (``stamp_ns`` for ``TwistStamped``)."""
        a, b = float(u[0]), float(u[1])
        if not self.kinematic:
            dims = [msg.MultiArrayDimension(label="wheels", size=2, stride=2)]
            return msg.Float64MultiArray(layout=msg.MultiArrayLayout(dim=dims),
                                         data=[b, a] if self._left_first else [a, b])  # fmt: skip
        twist = msg.Twist(linear=msg.Vector3(a, 0.0, 0.0), angular=msg.Vector3(0.0, 0.0, b))
        if self.cls is msg.Twist:
            return twist
        header = msg.Header(stamp=msg.to_stamp(stamp_ns), frame_id=self.options.child_frame)
        return msg.TwistStamped(header=header, twist=twist)

    def decode(self, m: Any) -> tuple[float, float] | None:
        """``u`` from a message, or ``None`` when it is not a finite command of two values."""
        if self.kinematic:
            t = m.twist if isinstance(m, msg.TwistStamped) else m
            u = (t.linear.x, t.angular.z)
        else:
            if len(m.data) != 2:
                return None
            u = (m.data[1], m.data[0]) if self._left_first else (m.data[0], m.data[1])
        return u if all(math.isfinite(x) for x in u) else None


@contextlib.contextmanager
def stop_on_signals() -> Iterator[threading.Event]:
    """Within the block SIGINT and SIGTERM set the event (the node's loop stops cleanly) instead of raising.

    The event's ``signum`` is then the signal's name, ``"SIGINT"`` or ``"SIGTERM"``.
    """
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():  # signals go to the main thread only
        yield stop
        return

    def handler(signum: int, frame: Any) -> None:
        stop.signum = signal.Signals(signum).name  # type: ignore[attr-defined]
        stop.set()

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def settle_garbage() -> None:
    """Collect, then freeze what the set-up made: the cycles' garbage collections no longer walk it (latency)."""
    import gc

    gc.collect()
    gc.freeze()


def percentiles_ms(latencies_ns: list[int]) -> tuple[float, float]:
    """``(median, p99)`` of latencies in nanoseconds, as milliseconds (``nan`` when there are none)."""
    if not latencies_ns:
        return math.nan, math.nan
    arr = np.asarray(latencies_ns, dtype=float) * 1e-6
    return float(np.median(arr)), float(np.percentile(arr, 99))
