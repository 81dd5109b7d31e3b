"""``varipole animate``: a finished run as a GIF or an MP4.

Each frame shows the robot to scale (chassis, both wheels, a heading
arrow) on its trail, the desired path and the desired point, a time stamp
and an inset of the distance ``|e|`` to the desired point on a log scale
with the current time marked. Frames are drawn by blitting: the axes, the
desired path and the inset's curve are rendered once; each frame restores
that background and draws only what moves, so a frame costs a few
milliseconds. GIFs are written by Pillow (a palette taken from the first
frame), MP4s by ffmpeg through ``imageio-ffmpeg`` (H.264, yuv420p: plays in
every browser).
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from .._errors import MissingDependency, ScenarioError
from .._numbers import real, whole
from .._run_folder import read_run

__all__ = ["AnimationOptions", "Frames", "frame_times", "parse_size", "write_animation", "FORMATS"]

#: The file formats and their default names.
FORMATS = {"gif": "animation.gif", "mp4": "animation.mp4"}


@dataclass(frozen=True, kw_only=True)
class AnimationOptions:
    """What ``varipole animate`` draws.

    Parameters
    ----------
    fps : float
        Frames per second of the file (1 to 60).
    speed : float
        Run seconds per second of the file (``2`` plays the run twice as fast).
    size : tuple of int
        ``(width, height)`` in pixels, each from 160 to 3840 (even, for H.264).
    fmt : {"gif", "mp4"}
    """

    fps: float = 20.0
    speed: float = 1.0
    size: tuple[int, int] = (720, 540)
    fmt: str = "gif"

    def __post_init__(self) -> None:
        real(self.fps, "--fps", positive=True, low=1.0, high=60.0)
        real(self.speed, "--speed", positive=True, low=0.01, high=1000.0)
        if self.fmt not in FORMATS:
            raise ScenarioError("--format", f"must be one of {', '.join(FORMATS)}; got {self.fmt!r}.")
        w, h = self.size
        for n, name in ((w, "width"), (h, "height")):
            whole(n, f"--size {name}", minimum=160, maximum=3840)
            if n % 2:
                raise ScenarioError("--size", f"{name} must be even (H.264 needs it); got {n}.")


def parse_size(text: str) -> tuple[int, int]:
    """``"WxH"`` or ``"W"`` (height 3/4 of it, made even) as ``(width, height)`` pixels."""
    parts = text.lower().split("x")
    try:
        nums = [int(p) for p in parts]
    except ValueError:
        nums = []
    if len(nums) not in (1, 2):
        raise ScenarioError("--size", f"must be WIDTHxHEIGHT or WIDTH in pixels, e.g. 720x540; got {text!r}.")
    if len(nums) == 1:
        nums.append(2 * round(nums[0] * 3 / 8))
    return nums[0], nums[1]


def frame_times(t_end: float, fps: float, speed: float) -> np.ndarray:
    """Run times of the frames: every ``speed / fps`` s from 0, the run's end included as the last frame."""
    step = speed / fps
    n = int(math.floor(t_end / step + 1e-9)) + 1
    times = np.arange(n) * step
    return times if math.isclose(times[-1], t_end, abs_tol=1e-9 * max(1.0, t_end)) else np.append(times, t_end)


def _body(x: float, y: float, theta: float, b: float, r: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Outlines (``(k, 2)`` world points) of the chassis, right wheel, left wheel and heading arrow."""
    c, s = math.cos(theta), math.sin(theta)
    rot = np.array([[c, -s], [s, c]])

    def place(points: list[tuple[float, float]]) -> np.ndarray:
        return np.asarray(points) @ rot.T + (x, y)

    w = 0.12 * b  # wheel width
    chassis = place([(-0.9 * b, -0.8 * b), (0.9 * b, -0.8 * b), (0.9 * b, 0.8 * b), (-0.9 * b, 0.8 * b)])
    right = place([(-r, -b - w), (r, -b - w), (r, -b + w), (-r, -b + w)])
    left = place([(-r, b - w), (r, b - w), (r, b + w), (-r, b + w)])
    arrow = place([(0.2 * b, -0.35 * b), (1.25 * b, 0.0), (0.2 * b, 0.35 * b)])
    return chassis, right, left, arrow


def _equal_limits(ax, lo: tuple[float, float], hi: tuple[float, float], size: tuple[int, int]) -> None:  # noqa: ANN001
    """Axis limits holding the box ``lo``-``hi`` at equal scale in both axes, filling the axes."""
    box = ax.get_position()
    aspect = (box.height * size[1]) / (box.width * size[0])  # height/width of the axes in pixels
    (x0, y0), (x1, y1) = lo, hi
    w, h = x1 - x0, y1 - y0
    if h / w < aspect:
        y0, y1 = (y0 + y1) / 2 - w * aspect / 2, (y0 + y1) / 2 + w * aspect / 2
    else:
        x0, x1 = (x0 + x1) / 2 - h / aspect / 2, (x0 + x1) / 2 + h / aspect / 2
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)


class Frames:
    """The frames of a run, drawn on one matplotlib figure by blitting.

    Parameters
    ----------
    summary : dict
        The run's ``summary.json``.
    col : dict of str to ndarray
        The run's ``trajectory.csv`` by column, each ``(T,)``.
    size : tuple of int
        ``(width, height)`` pixels.
    """

    def __init__(self, summary: dict[str, Any], col: dict[str, np.ndarray], size: tuple[int, int]) -> None:
        import matplotlib
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.patches import Polygon

        from .. import _style
        from .._style import COLOUR

        self.col = col
        robot = summary.get("parameters", {}).get("plant_robot") or summary.get("parameters", {}).get("robot") or {}
        self.b = float(robot.get("half_track", 0.2))
        self.r = float(robot.get("wheel_radius", 0.05))
        self.t = col["t"]
        self.theta = np.unwrap(col["theta"])
        self.distance = np.maximum(np.hypot(col["e1"], col["e2"]), 1e-16)
        dpi = 100
        with matplotlib.rc_context({**_style.RC, "axes.grid": True}):
            from matplotlib.figure import Figure

            fig = Figure(figsize=(size[0] / dpi, size[1] / dpi), dpi=dpi)
            canvas = FigureCanvasAgg(fig)
            ax = fig.add_axes((0.1, 0.1, 0.86, 0.86))
            x, y, xd, yd = col["x"], col["y"], col["x_d"], col["y_d"]
            pad = 1.6 * self.b
            lo = np.minimum(np.min(x), np.min(xd)) - pad, np.minimum(np.min(y), np.min(yd)) - pad
            hi = np.maximum(np.max(x), np.max(xd)) + pad, np.maximum(np.max(y), np.max(yd)) + pad
            _equal_limits(ax, lo, hi, size)
            ax.plot(xd, yd, "--", color=COLOUR["desired"], lw=0.9, label="desired path")
            ax.set_xlabel(_style.label("x"))
            ax.set_ylabel(_style.label("y"))
            self.trail, = ax.plot([], [], color=COLOUR["run"], lw=1.6, alpha=0.7, label="robot trail")
            self.point, = ax.plot([], [], "x", color=COLOUR["desired"], ms=8, mew=1.6, label="desired point")
            style = dict(closed=True, animated=True)
            self.chassis = ax.add_patch(Polygon(np.zeros((4, 2)), fc=COLOUR["run"], ec="k", lw=0.6, alpha=0.5,
                                                **style))  # fmt: skip
            self.wheels = [ax.add_patch(Polygon(np.zeros((4, 2)), fc="#222222", ec="k", lw=0.4, **style)) for _ in "rl"]
            self.arrow = ax.add_patch(Polygon(np.zeros((3, 2)), fc="white", ec="k", lw=0.5, **style))
            for artist in (self.trail, self.point):
                artist.set_animated(True)
            from matplotlib.lines import Line2D
            from matplotlib.patches import Patch

            handles = [Line2D([], [], color=COLOUR["desired"], ls="--", lw=0.9, label="desired path"),
                       Line2D([], [], color=COLOUR["desired"], marker="x", ls="", ms=7, mew=1.5, label="desired point"),
                       Line2D([], [], color=COLOUR["run"], lw=1.6, alpha=0.7, label="robot trail"),
                       Patch(fc=COLOUR["run"], ec="k", alpha=0.5, label="robot (to scale)")]  # fmt: skip
            ax.legend(handles=handles, loc="upper left", fontsize=7)
            inset = ax.inset_axes((0.64, 0.1, 0.33, 0.26))
            inset.plot(self.t, self.distance, color=COLOUR["distance"], lw=0.9)
            _style.log_axis(inset)
            inset.set_xlim(self.t[0], self.t[-1])
            inset.tick_params(labelsize=7, pad=1)
            inset.set_title(r"$|e|$ (m)", fontsize=7, pad=2)
            inset.patch.set_alpha(0.85)
            self.now, = inset.plot([], [], "o", color=COLOUR["distance"], ms=4, animated=True)
            self.cursor = inset.axvline(0.0, color="0.3", lw=0.6, animated=True)
            canvas.draw()
            self.background = canvas.copy_from_bbox(fig.bbox)
        self.fig, self.canvas, self.ax, self.inset = fig, canvas, ax, inset
        self.size = size
        from matplotlib import font_manager
        from PIL import ImageFont

        # the time stamp is drawn by Pillow: matplotlib's text costs ~20 ms a frame, Pillow's ~0.1 ms
        self.font = ImageFont.truetype(font_manager.findfont("DejaVu Sans Mono"), max(11, size[1] // 40))
        self.stamp_at = (int(0.95 * size[0]), int(0.05 * size[1]))  # top right, in pixels from the top left

    def frame(self, t: float):  # noqa: ANN201
        """The frame at run time ``t`` as a Pillow RGB image of :attr:`size`."""
        from PIL import Image, ImageDraw

        col, ts = self.col, self.t
        x, y = float(np.interp(t, ts, col["x"])), float(np.interp(t, ts, col["y"]))
        theta = float(np.interp(t, ts, self.theta))
        k = int(np.searchsorted(ts, t, side="right"))
        self.canvas.restore_region(self.background)
        self.trail.set_data(np.append(col["x"][:k], x), np.append(col["y"][:k], y))
        self.point.set_data([np.interp(t, ts, col["x_d"])], [np.interp(t, ts, col["y_d"])])
        chassis, right, left, arrow = _body(x, y, theta, self.b, self.r)
        self.chassis.set_xy(chassis)
        self.wheels[0].set_xy(right)
        self.wheels[1].set_xy(left)
        self.arrow.set_xy(arrow)
        d = float(np.exp(np.interp(t, ts, np.log(self.distance))))
        self.now.set_data([t], [d])
        self.cursor.set_xdata([t, t])
        for artist in (self.trail, *self.wheels, self.chassis, self.arrow, self.point):
            self.ax.draw_artist(artist)
        self.inset.draw_artist(self.cursor)
        self.inset.draw_artist(self.now)
        img = Image.frombuffer("RGBA", self.size, self.canvas.buffer_rgba(), "raw", "RGBA", 0, 1).convert("RGB")
        ImageDraw.Draw(img).text(self.stamp_at, f"t = {t:6.2f} s   |e| = {d:.1e} m", fill=(0, 0, 0), font=self.font,
                                 anchor="ra")  # fmt: skip
        return img


def _progress(done: int, total: int) -> None:
    width = 30
    filled = width * done // total
    end = "\n" if done == total else ""
    print(f"\rvaripole animate [{'#' * filled}{'.' * (width - filled)}] {done}/{total} frames", end=end,
          file=sys.stderr, flush=True)  # fmt: skip


def write_animation(
    run_dir: str | os.PathLike[str],
    path: str | os.PathLike[str],
    options: AnimationOptions = AnimationOptions(),
    *,
    progress: Callable[[int, int], None] | None = None,
) -> int:
    """Draw the run in ``run_dir`` into the file ``path`` (GIF or MP4 as ``options.fmt``); the frames written.

    ``path`` is written whole or not at all by the caller's folder
    machinery (:func:`varipole.export.atomic_folder`): pass a path inside
    its temporary folder. ``progress(done, total)`` is called after each frame.

    Raises
    ------
    ScenarioError
        ``run_dir`` is not a finished run's folder.
    MissingDependency
        MP4 without ``imageio-ffmpeg``.
    """
    summary, col = read_run(run_dir)
    if col["t"].size < 2:
        raise ScenarioError("DIR", f"{os.fspath(run_dir)!r}: the run has fewer than two samples; nothing moves.")
    writer = _mp4_writer(path, options) if options.fmt == "mp4" else None
    frames = Frames(summary, col, options.size)
    times = frame_times(float(col["t"][-1] - col["t"][0]), options.fps, options.speed) + col["t"][0]
    report = progress or (lambda done, total: None)
    if writer is not None:
        writer.send(None)
        for i, t in enumerate(times):
            writer.send(frames.frame(t).tobytes())
            report(i + 1, len(times))
        writer.close()
        return len(times)
    from PIL import Image

    images = []
    palette = None
    for i, t in enumerate(times):
        img = frames.frame(t)
        if palette is None:
            palette = img.quantize(colors=96, method=Image.Quantize.MEDIANCUT)
        images.append(img.quantize(palette=palette, dither=Image.Dither.NONE))
        report(i + 1, len(times))
    duration = round(1000.0 / options.fps)
    images[0].save(path, format="GIF", save_all=True, append_images=images[1:], duration=duration, loop=0,
                   optimize=False, disposal=1)  # fmt: skip
    return len(images)


def _mp4_writer(path: str | os.PathLike[str], options: AnimationOptions) -> Any:
    try:
        import imageio_ffmpeg
    except ImportError:
        raise MissingDependency("an MP4 animation", "imageio_ffmpeg", "video") from None
    return imageio_ffmpeg.write_frames(os.fspath(path), options.size, fps=options.fps, codec="libx264",
                                       pix_fmt_in="rgb24", pix_fmt_out="yuv420p", quality=7, macro_block_size=2,
                                       ffmpeg_log_level="error")  # fmt: skip
