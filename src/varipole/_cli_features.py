"""The ``varipole`` sub-commands of the features around the simulator: identify, sweep, ros, bag.

Each is a thin layer over its sub-package (:mod:`varipole.identify`,
:mod:`varipole.sweep`, :mod:`varipole.ros`), which is imported only when
the command runs.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ._cli_common import (
    _OUT_HELP,
    _OVERWRITE_HELP,
    EXIT_OK,
    _BadInput,
    _load,
    _num,
    _out_folder,
    _print_rows,
    _warn,
    _whole,
    _writing,
)
from ._errors import VaripoleError
from ._outdir import check_signals

#: The identification API's argument names and the options that set them.
_IDENTIFY_OPTIONS = {"window": "--window", "torque_limit": "--torque-limit", "wheel_torque": "--torque-limit",
                     "wheel_radius": "--wheel-radius", "half_track": "--half-track", "floor.width": "--floor",
                     "floor.depth": "--floor", "max_speed": "--max-speed", "wheel_speed": "--wheel-speed",
                     "duration": "--duration", "rate": "--rate", "noise": "--noise",
                     "condition_target": "--condition-target", "floor": "--floor", "lateral": "--lateral",
                     "odom_topic": "--odom-topic", "effort_topic": "--effort-topic", "name": "--name",
                     "robot.wheel_radius": "--wheel-radius", "robot.half_track": "--half-track",
                     "wheel_speeds": "--fit-geometry"}  # fmt: skip


def _as_options(message: str) -> str:
    """A message of the identification API with its leading argument name spelled as the option."""
    for name, option in _IDENTIFY_OPTIONS.items():
        if message.startswith(f"`{name}`"):
            return f"`{option}`" + message[len(name) + 2 :]
    return message


def _cmd_identify(args: argparse.Namespace) -> int:
    """``varipole identify DATA`` (fit m, d, I) or ``varipole identify --plan`` (an excitation scenario)."""
    from . import identify as ident

    if args.plan:
        return _cmd_identify_plan(args, ident)
    if args.data is None:
        raise _BadInput("`DATA`: give a finished run's folder or a CSV file to identify, or --plan for an excitation.")
    try:
        bag = {"odom_topic": args.odom_topic, "effort_topic": args.effort_topic, "right_first": args.right_first}
        drive, known = ident.read_drive(args.data, torque_hold=args.torque_hold, bag=bag)
        lengths = {}
        geometry = ident.fit_geometry(drive) if args.fit_geometry else None
        for option, key in (("--wheel-radius", "wheel_radius"), ("--half-track", "half_track")):
            value = getattr(args, key) if getattr(args, key) is not None else known.get(key)
            if geometry is not None:
                value = (geometry[0] if key == "wheel_radius" else geometry[1]).value
            if value is None:
                raise _BadInput(f"`{option}`: is required for a CSV file or a bag (the fit takes r and b as measured), in m.")
            lengths[key] = value
        limit = args.torque_limit if args.torque_limit is not None else known.get("wheel_torque")
        result = ident.identify(drive, **lengths, torque_limit=limit, window=args.window, friction=args.friction,
                                 lateral=args.lateral)  # fmt: skip
    except VaripoleError as exc:  # bad data: one line naming the column or option
        raise _BadInput(_as_options(str(exc))) from None
    stem = Path(args.data.rstrip("/")).name
    stem = stem[: -len(".csv")] if stem.endswith(".csv") else stem
    data_path = Path(args.data)  # a folder's files too: the output may not replace the folder read
    inputs = [str(f) for f in data_path.iterdir() if f.is_file()] if data_path.is_dir() else [args.data]
    out = _out_folder(args, Path("varipole-out") / f"identify-{stem or 'data'}", inputs)
    with out:
        check_signals()
        with _writing(out):
            ident.write_identification(out, result, figures=not args.no_plots, geometry=geometry)
    for text in result.warnings:
        _warn(text)
    rows = [(name, f"{e.value:.6g} ± {e.std_error:.2g} {e.unit}  (95 %: {e.low:.6g} .. {e.high:.6g})")
            for name, e in (("mass m", result.mass), ("com offset d", result.com_offset), ("inertia I", result.inertia))]  # fmt: skip
    if geometry is not None:
        rows += [(name, f"{e.value:.6g} ± {e.std_error:.2g} m (from the wheel speeds; not propagated)")
                 for name, e in zip(("wheel radius r", "half track b"), geometry)]  # fmt: skip
    rows += [
        ("data", f"{drive.n} samples at {drive.rate:.4g} Hz, {drive.duration:.4g} s; window {result.window_s:.3g} s"
                 f"; {result.saturated} saturated samples, {result.excluded} windows excluded"),
        ("excitation", result.verdict),
        ("consistency", f"chi-square {result.consistency[0]:.3g}, p = {result.consistency[1]:.2g}"),
        ("written to", out.shown),
    ]  # fmt: skip
    _print_rows(rows)
    print()
    print(ident.robot_toml(result), end="")
    return EXIT_OK


def _cmd_identify_plan(args: argparse.Namespace, ident) -> int:  # noqa: ANN001
    from .models import RobotParams

    robot = _load(args.robot, "`--robot`").robot if args.robot else RobotParams()
    if args.data is not None:
        raise _BadInput(f"`--plan`: plans a drive; it takes no DATA (got {args.data!r}).")
    try:
        from dataclasses import replace

        robot = replace(robot, **{k: getattr(args, k) for k in ("wheel_radius", "half_track") if getattr(args, k) is not None})
        plan = ident.plan_excitation(
            robot=robot, floor=tuple(args.floor), max_speed=args.max_speed, wheel_torque=args.torque_limit,
            wheel_speed=args.wheel_speed, duration=args.duration, rate=args.rate, noise=args.noise,
            condition_target=args.condition_target, name=args.name,
        )  # fmt: skip
    except VaripoleError as exc:
        raise _BadInput(_as_options(str(exc))) from None
    out = _out_folder(args, Path("varipole-out") / f"plan-{args.name}", [args.robot] if args.robot else [])
    with out:
        check_signals()
        with _writing(out):
            ident.write_plan(out, plan)
    pred = plan.predicted
    rows = [
        ("scenario", f"{Path(out.shown) / (args.name + '.toml')} (drive it: `varipole run` it, or reference.csv)"),
        ("drive", plan.scenario["description"]),
        ("peaks", ", ".join(f"{k} {v:.3g}" for k, v in plan.peaks.items())),
        ("condition number", f"{pred.condition_number:.3g} (target <= {args.condition_target:g})"),
        ("predicted std errors", ", ".join(f"{e.name} {100 * e.std_error / abs(e.value):.2g} %" for e in pred.estimates)
                                 + f" (noise {100 * args.noise:g} % of the RMS speeds)"),
        ("written to", out.shown),
    ]  # fmt: skip
    _print_rows(rows)
    return EXIT_OK


def _cmd_sweep(args: argparse.Namespace) -> int:
    from .sweep import load_sweep, run_sweep

    try:
        sweep = load_sweep(args.sweep)
    except VaripoleError as exc:
        raise _BadInput(f"{args.sweep!r}: {exc}") from None
    backends = [o for o, v in (("--jobs", args.jobs), ("--scheduler", args.scheduler),
                               ("--local-cluster", args.local_cluster)) if v is not None]  # fmt: skip
    if len(backends) > 1:
        raise _BadInput(f"`{backends[0]}` and `{backends[1]}`: choose one backend.")
    jobs = _whole(args.jobs, "--jobs", 1) if args.jobs is not None else None
    local = _whole(args.local_cluster, "--local-cluster", 1) if args.local_cluster is not None else None
    chunk = _whole(args.chunk_size, "--chunk-size", 1) if args.chunk_size is not None else None
    every = _whole(args.save_trajectories, "--save-trajectories", 1) if args.save_trajectories is not None else 0
    inputs = [args.sweep] + ([str(sweep.base_path)] if sweep.base_path is not None else [])
    out = _out_folder(args, Path("varipole-out") / f"sweep-{Path(args.sweep).stem}", inputs)
    with out:
        with _writing(out):
            summary = run_sweep(sweep, out, chunk_size=chunk or 1000, jobs=jobs, scheduler=args.scheduler,
                                local_cluster=local, resume=args.resume, save_every=every,
                                figures=not args.no_plots)  # fmt: skip
    _print_rows([
        ("sweep", f"{summary['count']} runs of {summary['base']} (seed {summary['seed']})"),
        ("success", f"{_num(summary['success_rate'], '.1f', scale=100)} % within {summary['tolerance_m']:g} m"),
        ("failed", str(summary["failed"])),
        ("median settling (s)", _num(summary["median_settling_time_s"], ".3g")),
        ("wall time (s)", f"{summary['wall_time_s']:.1f}"),
        ("written to", out.shown),
    ])  # fmt: skip
    return EXIT_OK


def _cmd_ros(args: argparse.Namespace) -> int:
    from ._errors import ScenarioError
    from .ros import _cli

    scenario = _load(args.scenario)
    try:
        node = _cli.build(args, scenario)
    except ScenarioError as exc:
        raise _BadInput(str(exc)) from None
    return _cli.run(node)


def _cmd_bag(args: argparse.Namespace) -> int:
    from ._errors import ScenarioError
    from .ros.bag import read_run, write_bag

    try:
        read_run(args.run_dir)
    except ScenarioError as exc:
        raise _BadInput(str(exc)) from None
    run_dir = Path(args.run_dir)
    base = run_dir.resolve()
    out = _out_folder(args, base.with_name(base.name + "-bag"), [str(run_dir / "summary.json")])
    with out, _writing(out):
        counts = write_bag(run_dir, out, storage=args.storage)
    print(f"bag {out.shown} ({args.storage}): " + ", ".join(f"{k} {n}" for k, n in counts.items()))
    return EXIT_OK


def _cmd_retime(args: argparse.Namespace) -> int:
    """``varipole retime ROUTE.csv --out plan.csv``: a limit-aware timing of a route (:mod:`varipole.paths`)."""
    from ._errors import ScenarioError
    from .paths._cli import retime

    try:
        info = retime(args, _load)
    except ScenarioError as exc:
        raise _BadInput(str(exc)) from None
    ratios = ", ".join(f"{k} {_num(v, '.3f')}" for k, v in info["ratios"].items())
    _print_rows([("route", args.route), ("model", info["model"]), ("duration (s)", _num(info["duration"], ".4f")),
                 ("segments", str(info["segments"])), ("binding", str(info["binding"])),
                 ("demand/limit", f"{ratios} (margin {info['margin']:g})"), ("written to", args.out)])  # fmt: skip
    return EXIT_OK


def add_feature_parsers(sub) -> None:  # noqa: ANN001
    """Add the identify, ros, bag, sweep and retime sub-commands to ``sub`` (argparse sub-parsers)."""
    i = sub.add_parser(
        "identify", help="identify the robot's mass, inertia and centre-of-mass offset from a recorded drive",
        description="Fit m, d, I (r and b given) to a finished run's folder or a CSV (t, v, omega, tau_r, tau_l); "
        "write robot.toml (a [robot] table), identify.json and figures/accelerations.*. With --plan, write "
        "an excitation scenario instead.",
    )  # fmt: skip
    i.add_argument("data", metavar="DATA", nargs="?", help="a `varipole run` output folder, a CSV file or a ROS 2 bag")
    i.add_argument("--wheel-radius", type=float, metavar="R", help="r, m (default: the run's; required for a CSV)")
    i.add_argument("--half-track", type=float, metavar="B", help="b, m (default: the run's; required for a CSV)")
    i.add_argument("--torque-limit", type=float, metavar="T",
                   help="wheel torque limit, N m: saturated samples are excluded (default: the run's [limits]); "
                        "with --plan, the limit to plan within")  # fmt: skip
    i.add_argument("--fit-geometry", action="store_true",
                   help="estimate r and b from the wheels' spin rates (CSV columns wheel_speed_r, wheel_speed_l) first")  # fmt: skip
    i.add_argument("--window", type=int, metavar="N", help="differentiator window, odd samples (default: chosen)")
    i.add_argument("--friction", choices=("contact", "none"), default="contact",
                   help="contact (default): also fit the drag of a sliding contact (caster, skid); "
                        "none: the paper's model alone")  # fmt: skip
    i.add_argument("--lateral", choices=("auto", "pose", "none"), default="auto",
                   help="account for the axle's sideways tyre slip from the recorded pose (x, y, theta): "
                        "auto (default) when the pose is precise enough")  # fmt: skip
    i.add_argument("--torque-hold", choices=("zoh", "linear"),
                   help="torques held between samples (zoh) or continuous (default: zoh, or the run's)")  # fmt: skip
    i.add_argument("--odom-topic", default="/odom", metavar="TOPIC",
                   help="a bag's nav_msgs/msg/Odometry topic (default /odom)")  # fmt: skip
    i.add_argument("--effort-topic", default="/effort_controller/commands", metavar="TOPIC",
                   help="a bag's std_msgs/msg/Float64MultiArray wheel efforts, left first "
                        "(default /effort_controller/commands)")  # fmt: skip
    i.add_argument("--right-first", action="store_true", help="the bag's efforts list the right wheel first")
    i.add_argument("--plan", action="store_true", help="plan an excitation drive: write a scenario for `varipole run`")
    i.add_argument("--floor", type=float, nargs=2, metavar=("W", "D"), default=(3.0, 3.0),
                   help="--plan: free floor width and depth, m, centred on the start (default 3 3)")  # fmt: skip
    i.add_argument("--max-speed", type=float, default=1.0, metavar="V", help="--plan: largest speed, m/s (default 1)")
    i.add_argument("--wheel-speed", type=float, metavar="W", help="--plan: wheel speed limit, rad/s")
    i.add_argument("--duration", type=float, default=30.0, metavar="T", help="--plan: drive length, s (default 30)")
    i.add_argument("--rate", type=float, default=50.0, metavar="HZ", help="--plan: control and recording rate (default 50)")
    i.add_argument("--noise", type=float, default=0.01, metavar="F",
                   help="--plan: expected speed noise as a fraction of the RMS speeds (default 0.01)")  # fmt: skip
    i.add_argument("--condition-target", type=float, default=20.0, metavar="C",
                   help="--plan: largest acceptable condition number (default 20)")  # fmt: skip
    i.add_argument("--robot", metavar="SCENARIO", help="--plan: take the nominal [robot] from this scenario")
    i.add_argument("--name", default="excitation", help="--plan: the scenario's name (default excitation)")
    i.add_argument("--out", metavar="DIR", help=_OUT_HELP.format("identify-<DATA>, or plan-<name> with --plan"))
    i.add_argument("--overwrite", action="store_true", help=_OVERWRITE_HELP)
    i.add_argument("--no-plots", action="store_true", help="skip the figure")
    i.set_defaults(func=_cmd_identify)

    from .ros._cli import add_bag_parser, add_parsers

    add_parsers(sub, _cmd_ros)
    add_bag_parser(sub, _cmd_bag, "bag folder (default DIR-bag beside DIR); replaced whole if varipole wrote it, "
                   "a non-empty folder it did not write is refused", _OVERWRITE_HELP)
    sw = sub.add_parser(
        "sweep", help="run a Monte-Carlo or parameter study (a sweep file)",
        description="Run every run of SWEEP.toml in batches; write results.parquet, results.csv, the sweep file, "
        "versions.json, summary.json and figures/.",
    )  # fmt: skip
    sw.add_argument("sweep", metavar="SWEEP.toml", help="the sweep file (see the README's Sweeps section)")
    sw.add_argument("--out", metavar="DIR", help=_OUT_HELP.format("sweep-<file name>"))
    sw.add_argument("--overwrite", action="store_true", help=_OVERWRITE_HELP + "; also drops an interrupted run's chunks")
    sw.add_argument("--resume", action="store_true", help="keep the chunks an interrupted run of this sweep finished")
    sw.add_argument("--chunk-size", metavar="N", help="runs per chunk (a task, a file; default 1000)")
    sw.add_argument("--jobs", metavar="N", help="run the chunks in N worker processes on this machine")
    sw.add_argument("--scheduler", metavar="ADDRESS", help="run the chunks on a running Dask scheduler (tcp://host:8786)")
    sw.add_argument("--local-cluster", metavar="N", help="start a Dask LocalCluster of N workers on 127.0.0.1")
    sw.add_argument("--save-trajectories", metavar="EVERY",
                    help="also keep every EVERY-th sample of each run's trajectory (in results.parquet)")  # fmt: skip
    sw.add_argument("--no-plots", action="store_true", help="skip the figures")
    sw.set_defaults(func=_cmd_sweep)

    _add_retime_parser(sub)


#: The limits ``retime --limits`` takes (the fields of :class:`varipole.hardware.Limits`; a test holds them equal).
_RETIME_LIMITS = ("wheel_torque", "wheel_speed", "linear_acceleration", "angular_acceleration")


def _add_retime_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``retime`` (:mod:`varipole.paths._cli`) to the ``varipole`` sub-command parsers."""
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
                   help=f"limits ({', '.join(_RETIME_LIMITS)}), over the scenario's")  # fmt: skip
    r.add_argument("--robot", nargs="+", metavar="KEY=VALUE", default=[],
                   help="robot parameters (mass, inertia, com_offset, wheel_radius, half_track), over the scenario's")
    r.add_argument("--max-speed", metavar="V", help="bound on |v|, m/s")
    r.add_argument("--margin", metavar="M", default="0.8", help="fraction of every limit the plan may use (default 0.8)")
    r.add_argument("--smoothing", metavar="M", help="noise of the points, m (standard deviation per coordinate): a smoothing spline")
    r.add_argument("--sample-dt", metavar="DT", default="0.01", help="interval of the written rows, s (default 0.01)")
    r.set_defaults(func=_cmd_retime)
