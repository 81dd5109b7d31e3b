"""The ``varipole ros control|sim`` options and what they build (no DDS import until a command runs)."""

from __future__ import annotations

import argparse
import sys
from typing import Any

__all__ = ["add_parsers", "add_bag_parser", "build", "run"]


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", metavar="SCENARIO", help="a built-in name (see `varipole scenarios`) or a .toml path")
    p.add_argument("--domain", metavar="ID", help="DDS domain, 0 to 232 (default: ROS_DOMAIN_ID, else 0)")
    p.add_argument("--odom-topic", default="/odom", metavar="TOPIC", help="nav_msgs/msg/Odometry (default /odom)")
    p.add_argument("--cmd-topic", default="/cmd_vel", metavar="TOPIC",
                   help="geometry_msgs/msg/Twist of the kinematic law (default /cmd_vel)")  # fmt: skip
    p.add_argument("--effort-topic", default="/effort_controller/commands", metavar="TOPIC",
                   help="std_msgs/msg/Float64MultiArray wheel efforts of the dynamic law "
                        "(default /effort_controller/commands)")  # fmt: skip
    p.add_argument("--stamped", action="store_true", help="kinematic commands as geometry_msgs/msg/TwistStamped")
    p.add_argument("--wheel-order", default="left,right", metavar="ORDER",
                   help="order of the wheel efforts: left,right (ros2_control's, default) or right,left")  # fmt: skip
    p.add_argument("--timeout", type=float, default=0.5, metavar="S",
                   help="watchdog: a zero command after this long without input (default 0.5 s)")  # fmt: skip
    p.add_argument("--rate", type=float, metavar="HZ", help="control rate (default the scenario's, else 50 Hz)")
    p.add_argument("--duration", type=float, metavar="S", help="run this long instead of the scenario's duration")


def add_parsers(sub: Any, func: Any) -> None:
    """Add ``ros`` (with ``control`` and ``sim``) to the ``varipole`` sub-command parsers; ``func`` runs them."""
    ros = sub.add_parser("ros", help="run a scenario as ROS 2 nodes over DDS (no ROS install needed)",
                         description="ROS 2 nodes over DDS: the controller, or a simulated robot.")  # fmt: skip
    nodes = ros.add_subparsers(dest="node", required=True, metavar="NODE")
    c = nodes.add_parser("control", help="the controller node: odometry in, commands out",
                         description="Subscribe to odometry, publish one command per message at its stamp; "
                         "also /plan, /varipole/reference and /varipole/error.")  # fmt: skip
    _common(c)
    c.add_argument("--start-time", type=float, default=0.0, metavar="S",
                   help="scenario time of the first odometry message (default 0)")  # fmt: skip
    c.add_argument("--live-poles", action="store_true",
                   help="rescale the PD-eigenvalues live from /varipole/pole_scale (std_msgs/msg/Float64)")  # fmt: skip
    c.set_defaults(func=func)
    s = nodes.add_parser("sim", help="a simulated robot node: commands in, odometry and /tf out",
                         description="Simulate the scenario's robot (noise, delay, mismatch) and publish "
                         "its odometry at the control rate.")  # fmt: skip
    _common(s)
    s.add_argument("--lockstep", action="store_true",
                   help="step only when the command for the last odometry arrived (deterministic, fast)")  # fmt: skip
    s.add_argument("--wait", type=float, default=30.0, metavar="S",
                   help="wait this long for the controller before starting (default 30 s)")  # fmt: skip
    s.set_defaults(func=func)


def add_bag_parser(sub: Any, func: Any, out_help: str, overwrite_help: str) -> None:
    """Add ``bag`` to the ``varipole`` sub-command parsers; ``func`` runs it."""
    b = sub.add_parser("bag", help="write a finished run as a ROS 2 bag (MCAP or SQLite 3)",
                       description="Write the run folder DIR (from `varipole run`) as a ROS 2 bag: /odom, /tf, "
                       "the commands, /plan, /varipole/reference and /varipole/error, stamped in run time.")  # fmt: skip
    b.add_argument("run_dir", metavar="DIR", help="a folder `varipole run` wrote")
    b.add_argument("--out", metavar="BAG", help=out_help)
    b.add_argument("--overwrite", action="store_true", help=overwrite_help)
    b.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap", help="bag storage (default mcap)")
    b.set_defaults(func=func)


def build(args: argparse.Namespace, scenario: Any) -> Any:
    """The node the arguments ask for; :class:`~varipole.ScenarioError` on a bad option."""
    from ._node import NodeOptions, Topics, wheel_order
    from .wire import domain_id

    options = NodeOptions(
        domain=domain_id(args.domain), stamped=args.stamped, wheel_order=wheel_order(args.wheel_order),
        timeout=args.timeout, rate=args.rate, duration=args.duration,
        topics=Topics(odom=args.odom_topic, cmd=args.cmd_topic, effort=args.effort_topic),
    )  # fmt: skip
    if args.node == "control":
        from .control import ControllerNode

        return ControllerNode(scenario, options, start_time=args.start_time, live_poles=args.live_poles)
    from .._numbers import real
    from .sim import SimNode

    return SimNode(scenario, options, lockstep=args.lockstep, wait=real(args.wait, "--wait", positive=True))


def run(node: Any) -> int:
    """Run a built node; print its one-line summary; exit status 0."""
    summary = node.run()
    print(summary.line(), file=sys.stdout, flush=True)
    return 0
