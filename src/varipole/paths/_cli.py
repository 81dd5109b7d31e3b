"""``varipole retime ROUTE.csv``: time a route within the limits and write the timed plan as CSV.

Its parser is built with the others in :mod:`varipole._cli_features`, so that building the command
line does not import this package (and numpy with it).
"""

from __future__ import annotations

import argparse
from typing import Any

__all__ = ["retime"]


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
    limits = Limits(**(asdict(limits) | _pairs(args.limits, "--limits", tuple(f.name for f in fields(Limits)))))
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
