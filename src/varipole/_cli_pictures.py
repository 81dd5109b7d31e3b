"""The ``animate`` and ``report`` sub-commands: pictures of a finished run's folder (see :mod:`varipole.pictures`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ._cli_common import _OVERWRITE_HELP, EXIT_OK, _BadInput, _out_folder, _print_rows, _writing
from ._errors import ScenarioError

__all__ = ["add_picture_parsers"]


def _run_dir(value: str) -> Path:
    """The DIR argument: a folder holding a finished run's files (else bad input, one line)."""
    run_dir = Path(value)
    if not (run_dir / "summary.json").is_file():
        raise _BadInput(f"`DIR`: must be a folder `varipole run` (or `sweep`) wrote, with summary.json; "
                        f"got {value!r}.")  # fmt: skip
    return run_dir


def _cmd_animate(args: argparse.Namespace) -> int:
    import time

    from .export import atomic_folder
    from .pictures import animate as an

    run_dir = _run_dir(args.run_dir)
    try:
        size = an.parse_size(args.size)
        options = an.AnimationOptions(fps=args.fps, speed=args.speed, size=size, fmt=args.format)
    except ScenarioError as exc:
        raise _BadInput(str(exc)) from None
    base = run_dir.resolve()
    out = _out_folder(args, base.with_name(base.name + "-animation"), [str(run_dir / "summary.json")])
    interactive = sys.stderr.isatty()
    start = time.perf_counter()
    with out, _writing(out), atomic_folder(out) as tmp:
        try:
            n = an.write_animation(run_dir, tmp / an.FORMATS[args.format], options,
                                   progress=an._progress if interactive else None)  # fmt: skip
        except ScenarioError as exc:
            raise _BadInput(str(exc)) from None
    _print_rows([
        ("animation", f"{Path(out.shown) / an.FORMATS[args.format]} ({n} frames, {options.size[0]}x{options.size[1]}, "
                      f"{options.fps:g} fps, speed {options.speed:g})"),
        ("wall time (s)", f"{time.perf_counter() - start:.2f}"),
    ])  # fmt: skip
    return EXIT_OK


def _cmd_report(args: argparse.Namespace) -> int:
    from .export import atomic_folder
    from .pictures import report

    folder = Path(args.run_dir)
    try:
        what = report.kind(folder)
        page = report.report_html(folder)
    except ScenarioError as exc:
        raise _BadInput(str(exc)) from None
    base = folder.resolve()
    inputs = [str(p) for p in (folder / "summary.json", folder / "compare.json")]
    out = _out_folder(args, base.with_name(base.name + "-report"), inputs)
    with out, _writing(out), atomic_folder(out) as tmp:
        (tmp / "report.html").write_text(page, encoding="utf-8")
    _print_rows([("report", f"{Path(out.shown) / 'report.html'} ({what}, {len(page.encode()) / 1e6:.1f} MB, "
                            "self-contained)")])  # fmt: skip
    return EXIT_OK


def _folder_command(sub, name: str, summary: str, description: str, dir_help: str, suffix: str):  # noqa: ANN001, ANN202
    """A sub-command reading the folder DIR and writing the folder --out (default DIR-``suffix`` beside DIR)."""
    p = sub.add_parser(name, help=summary, description=description)
    p.add_argument("run_dir", metavar="DIR", help=dir_help)
    p.add_argument("--out", metavar="OUT", help=f"output folder (default DIR-{suffix} beside DIR); replaced whole if "
                   "varipole wrote it, a non-empty folder it did not write is refused")  # fmt: skip
    p.add_argument("--overwrite", action="store_true", help=_OVERWRITE_HELP)
    return p


def add_picture_parsers(sub) -> None:  # noqa: ANN001
    """Add the animate and report sub-commands to ``sub`` (argparse sub-parsers)."""
    a = _folder_command(
        sub, "animate", "animate a finished run or a sweep's robots (GIF or MP4)",
        "Draw the run folder DIR (from `varipole run`) as an animation: the robot to scale with its wheels and "
        "heading, its trail, the desired path and point, a time stamp and an |e| inset. A sweep folder (from "
        "`varipole sweep --save-trajectories N`) draws every robot it kept, the inset the envelope of their |e|.",
        "a folder `varipole run` or `varipole sweep --save-trajectories N` wrote", "animation",
    )  # fmt: skip
    a.add_argument("--format", choices=("gif", "mp4"), default="gif",
                   help="gif (Pillow, default) or mp4 (H.264 through imageio-ffmpeg: pip install 'varipole[video]')")  # fmt: skip
    a.add_argument("--fps", type=float, default=20.0, metavar="N", help="frames per second, 1 to 60 (default 20)")
    a.add_argument("--speed", type=float, default=1.0, metavar="X",
                   help="run seconds per second of animation (default 1: real time)")  # fmt: skip
    a.add_argument("--size", default="720x540", metavar="WxH", help="frame size in pixels, even (default 720x540)")
    a.set_defaults(func=_cmd_animate)

    r = _folder_command(
        sub, "report", "write one self-contained HTML page of a run, compare or sweep folder",
        "Write report.html for DIR (a folder `varipole run`, `compare` or `sweep` wrote): the scenario as read, "
        "the metrics, the stability verdict, the figures and animation, the versions; figures and styles inline, "
        "so the page opens with no network.",
        "a folder `varipole run`, `compare` or `sweep` wrote", "report",
    )  # fmt: skip
    r.set_defaults(func=_cmd_report)
