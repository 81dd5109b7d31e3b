"""``varipole retime ROUTE.csv``: time a route within the limits and write the timed plan as CSV."""

from __future__ import annotations

import argparse
from typing import Any

__all__ = ["add_retime_parser", "retime"]

_LIMIT_KEYS = ("wheel_torque", "wheel_speed", "linear_acceleration", "angular_acceleration")


def add_retime_parser(sub: Any, func: Any) -> None:
    """Add ``retime`` to the ``varipole`` sub-command parsers; ``func`` runs it."""
    r = sub.add_parser(
        "retime", help="time a geometric route (CSV of x, y) within the limits; write the timed plan",
        description="Fit a quintic spline through ROUTE.csv (columns x, y; split at cusps), find the fastest "
        "smooth timing whose commands stay within --margin of every limit, check it on a dense grid and "
        "write t, x, y, vx, vy, ax, ay (readable as a [trajectory] type = \"samples\" file).",
    )  # fmt: skip
    r.add_argument("route", metavar="ROUTE.csv", help="the route: a CSV file with a header row naming x and y")
    r.add_argument("--out", metavar="FILE", required=True, help="the timed plan CSV to write")
    r.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    r.add_argument("--scenario", metavar="SCENARIO", help="take the model, [robot] and [limits] from this scenario")
    r.add_argument("--model", choices=("kinematic", "dynamic"), help="the model (default: the scenario's, else dynamic)")
    r.add_argument("--limits", nargs="+", metavar="KEY=VALUE", default=[],
                   help=f"limits ({', '.join(_LIMIT_KEYS)}), over the scenario's")  # fmt: skip
    r.add_argument("--robot", nargs="+", metavar="KEY=VALUE", default=[],
                   help="robot parameters (mass, inertia, com_offset, wheel_radius, half_track), over the scenario's")
    r.add_argument("--max-speed", metavar="V", help="bound on |v|, m/s")
    r.add_argument("--margin", metavar="M", default="0.8", help="fraction of every limit the plan may use (default 0.8)")
    r.add_argument("--smoothing", metavar="M", help="noise of the points, m (standard deviation per coordinate): a smoothing spline")
    r.add_argument("--sample-dt", metavar="DT", default="0.01", help="interval of the written rows, s (default 0.01)")
    r.set_defaults(func=func)


def _pairs(values: list[str], option: str, allowed: tuple[str, ...]) -> dict[str, float]:
    from .._errors import ScenarioError
    from .._numbers import quoted

    out: dict[str, float] = {}
    for item in values:
        key, eq, text = item.partition("=")
        if not eq or key not in allowed:
            raise ScenarioError(option, f"must be KEY=VALUE with KEY one of {', '.join(allowed)}; got {quoted(item)}.")
        try:
            out[key] = float(text)
        except ValueError:
            raise ScenarioError(f"{option} {key}", f"must be a number; got {quoted(text)}.") from None
    return out


def _number(text: str | None, option: str, **rules: Any) -> float | None:
    from .._errors import ScenarioError
    from .._numbers import quoted, real

    if text is None:
        return None
    try:
        value = float(text)
    except ValueError:
        raise ScenarioError(option, f"must be a number; got {quoted(text)}.") from None
    return real(value, option, **rules)


def retime(args: argparse.Namespace, load: Any) -> dict[str, Any]:
    """Build the timing ``args`` ask for and write it; the timing's ``info``. ``load`` reads ``--scenario``."""
    from dataclasses import asdict, fields

    from .._errors import ScenarioError
    from ..hardware import Limits
    from ..models import RobotParams
    from ._export import plan_table, write_plan
    from ._table import read_route
    from ._timing import time_path

    robot, limits, model = RobotParams(), Limits(), "dynamic"
    if args.scenario:
        sc = load(args.scenario, "--scenario")
        robot, limits, model = sc.robot, sc.limits, sc.model
    model = args.model or model
    limits = Limits(**(asdict(limits) | _pairs(args.limits, "--limits", _LIMIT_KEYS)))
    robot = RobotParams(**(asdict(robot) | _pairs(args.robot, "--robot", tuple(f.name for f in fields(RobotParams)))))
    if model == "kinematic" and limits.wheel_torque is not None:
        raise ScenarioError("--limits wheel_torque", "applies to the dynamic model only (the kinematic plant takes "
                            "speeds); give --model dynamic.")  # fmt: skip
    margin = _number(args.margin, "--margin", positive=True, high=1.0)
    max_speed = _number(args.max_speed, "--max-speed", positive=True)
    smoothing = _number(args.smoothing, "--smoothing", nonnegative=True)
    sample_dt = _number(args.sample_dt, "--sample-dt", positive=True)
    path = read_route(args.route, smoothing=smoothing, field="ROUTE")
    timed = time_path(path, limits, robot, margin=margin, max_speed=max_speed)
    write_plan(args.out, plan_table(timed, timed.end_time, sample_dt), overwrite=args.overwrite)
    return dict(timed.info) | {"model": model}
