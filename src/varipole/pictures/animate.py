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

import json
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .._errors import MissingDependency, ScenarioError, VaripoleError
from .._numbers import real, whole
from .._run_folder import read_run

__all__ = ["AnimationOptions", "Frames", "Robots", "read_robots", "frame_times", "parse_size", "write_animation",
           "FORMATS"]

#: Above this many robots each is drawn as one outline (chassis and heading, no wheels), unstroked (for speed).
CROWD = 100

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


def _bodies(
    x: np.ndarray, y: np.ndarray, theta: np.ndarray, b: np.ndarray, r: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Outlines of ``N`` robots: chassis ``(N, 4, 2)``, right and left wheels ``(N, 4, 2)``, heading arrows ``(N, 3, 2)``.

    ``x, y, theta`` (m, m, rad) place each robot; ``b`` (half-track, m) and ``r`` (wheel radius, m) size it; all
    broadcast to shape ``(N,)``.
    """
    x, y, theta, b, r = np.broadcast_arrays(*(np.atleast_1d(np.asarray(a, dtype=float)) for a in (x, y, theta, b, r)))
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    bb, rr = b, r

    def place(px: list[np.ndarray], py: list[np.ndarray]) -> np.ndarray:
        u, v = np.stack(px, axis=-1), np.stack(py, axis=-1)  # the body frame's points, (N, k) each
        return np.stack([x[:, None] + c * u - s * v, y[:, None] + s * u + c * v], axis=-1)

    w = 0.12 * bb  # wheel width
    chassis = place([-0.9 * bb, 0.9 * bb, 0.9 * bb, -0.9 * bb], [-0.8 * bb, -0.8 * bb, 0.8 * bb, 0.8 * bb])
    right = place([-rr, rr, rr, -rr], [-bb - w, -bb - w, -bb + w, -bb + w])
    left = place([-rr, rr, rr, -rr], [bb - w, bb - w, bb + w, bb + w])
    arrow = place([0.2 * bb, 1.25 * bb, 0.2 * bb], [-0.35 * bb, 0.0 * bb, 0.35 * bb])
    return chassis, right, left, arrow


def _crowd_bodies(x: np.ndarray, y: np.ndarray, theta: np.ndarray, b: np.ndarray) -> np.ndarray:
    """One outline per robot of a crowd, ``(N, 5, 2)``: the chassis of :func:`_bodies` with a nose for the heading.

    Filling 4 polygons per robot (wheels, chassis, arrow) costs about 0.1 s a frame for 1000 robots; this
    one polygon a quarter of that.
    """
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    u = np.array([-0.9, 0.9, 1.25, 0.9, -0.9])[None, :] * b[:, None]
    v = np.array([-0.8, -0.8, 0.0, 0.8, 0.8])[None, :] * b[:, None]
    return np.stack([x[:, None] + c * u - s * v, y[:, None] + s * u + c * v], axis=-1)


def _quads(chassis: np.ndarray, right: np.ndarray, left: np.ndarray, arrow: np.ndarray) -> np.ndarray:
    """The outlines of :func:`_bodies` as one ``(4 N, 4, 2)`` array: wheels, chassis, arrows (its tip twice).

    One array of equal polygons is what matplotlib's ``PolyCollection.set_verts`` takes without building a
    path per polygon in Python (about 0.1 s a frame for 1000 robots otherwise).
    """
    arrow4 = np.concatenate([arrow[:, :2], arrow[:, 1:]], axis=1)  # base, tip, tip, base
    return np.concatenate([right, left, chassis, arrow4], axis=0)


def _body(x: float, y: float, theta: float, b: float, r: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Outlines (``(k, 2)`` world points) of one robot's chassis, right wheel, left wheel and heading arrow."""
    chassis, right, left, arrow = _bodies(np.array([x]), np.array([y]), np.array([theta]), np.array([b]), np.array([r]))
    return chassis[0], right[0], left[0], arrow[0]


def _equal_limits(ax, lo: tuple[float, float], hi: tuple[float, float], size: tuple[int, int]) -> None:  # noqa: ANN001
    """Axis limits holding the box ``lo``-``hi`` at equal scale in both axes, filling the axes."""
    box = ax.get_position()
    aspect = (box.height * size[1]) / (box.width * size[0])  # height/width of the axes in pixels
    (x0, y0), (x1, y1) = lo, hi
    w, h = max(x1 - x0, 1e-9), max(y1 - y0, 1e-9)
    if h / w < aspect:
        y0, y1 = (y0 + y1) / 2 - w * aspect / 2, (y0 + y1) / 2 + w * aspect / 2
    else:
        x0, x1 = (x0 + x1) / 2 - h / aspect / 2, (x0 + x1) / 2 + h / aspect / 2
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)


@dataclass(frozen=True)
class Robots:
    """The motion of ``N`` robots on one time grid, what :class:`Frames` draws.

    Attributes
    ----------
    t : ndarray, shape (T,)
        Sample times, s (increasing).
    x, y, theta : ndarray, shape (N, T)
        Poses, m and rad (NaN once a robot failed).
    x_d, y_d : ndarray, shape (N, T)
        The desired point of each robot, m.
    half_track, wheel_radius : ndarray, shape (N,)
        Each robot's geometry, m.
    what : str
        Where they come from (``"run"`` or ``"sweep"``), for the time stamp.
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    x_d: np.ndarray
    y_d: np.ndarray
    half_track: np.ndarray
    wheel_radius: np.ndarray
    what: str = "run"

    @property
    def count(self) -> int:
        """``N``, the number of robots."""
        return int(self.x.shape[0])

    @property
    def distance(self) -> np.ndarray:
        """``|e|``, the distance of each robot to its desired point, m, shape ``(N, T)``."""
        return np.hypot(self.x - self.x_d, self.y - self.y_d)


def _geometry(summary: dict[str, Any]) -> tuple[float, float]:
    params = summary.get("parameters", {})
    robot = params.get("plant_robot") or params.get("robot") or {}
    return float(robot.get("half_track", 0.2)), float(robot.get("wheel_radius", 0.05))


def read_robots(folder: str | os.PathLike[str]) -> Robots:
    """The robots of a finished run's folder (one robot) or of a sweep's (every run it kept the trajectory of).

    A sweep folder (``results.parquet``, from ``varipole sweep --save-trajectories N``) holds each run's
    ``(t, x, y, theta, e1, e2)`` every N-th sample; the desired point is ``(x - e1, y - e2)`` there, as in a
    run's ``trajectory.csv``. The geometry is the base scenario's simulated robot, or each run's where the
    sweep varied ``plant.half_track`` or ``plant.wheel_radius``.

    Raises
    ------
    ScenarioError
        Neither a run folder nor a sweep folder with trajectories.
    """
    path = Path(folder)
    if not (path / "results.parquet").is_file():
        summary, col = read_run(folder)
        b, r = _geometry(summary)
        one = {k: col[k][None, :] for k in ("x", "y", "theta", "x_d", "y_d")}
        return Robots(t=col["t"], **one, half_track=np.array([b]), wheel_radius=np.array([r]), what="run")
    return _sweep_robots(path)


def _sweep_robots(path: Path) -> Robots:
    from ..sweep.output import read_results

    shown = os.fspath(path)
    try:
        table = read_results(path)
        summary = json.loads((path / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ScenarioError("DIR", f"{shown!r}: not a sweep folder varipole wrote: {exc}.") from None
    if "trajectory" not in table.column_names:
        raise ScenarioError("DIR", f"{shown!r}: the sweep kept no trajectories; run it with `--save-trajectories N` "
                            "to animate it.")  # fmt: skip
    runs = table.column("trajectory").to_pylist()
    kept = [j for j, rows in enumerate(runs) if rows]
    lengths = {len(runs[j]) for j in kept}
    if not kept or len(lengths) != 1 or lengths == {1}:
        raise ScenarioError("DIR", f"{shown!r}: the sweep's trajectories are missing or of unequal lengths "
                            f"({sorted(lengths)[:3]} samples); nothing to animate.")  # fmt: skip
    data = np.array([runs[j] for j in kept], dtype=float)  # (N, T, 6): t, x, y, theta, e1, e2
    t = data[0, :, 0]
    x, y, theta, e1, e2 = (data[:, :, k] for k in range(1, 6))
    from .. import scenarios

    base = str(summary.get("base"))
    copy = path / Path(base).name  # the sweep folder holds a copy of a base scenario file
    try:
        sc = scenarios.load(copy) if copy.is_file() else scenarios.builtin(base)
        b0, r0 = sc.plant_robot.half_track, sc.plant_robot.wheel_radius
    except VaripoleError:  # the geometry is for drawing only: a default body if the base cannot be read
        b0, r0 = 0.2, 0.05
    geometry = []
    for key, default in (("plant.half_track", b0), ("plant.wheel_radius", r0)):
        values = np.asarray(table.column(key).to_pylist(), dtype=float)[kept] if key in table.column_names else None
        geometry.append(values if values is not None else np.full(len(kept), default))
    return Robots(t=t, x=x, y=y, theta=theta, x_d=x - e1, y_d=y - e2, half_track=geometry[0],
                  wheel_radius=geometry[1], what="sweep")  # fmt: skip


class Frames:
    """The frames of a run (or of a batch of robots), drawn on one matplotlib figure by blitting.

    Parameters
    ----------
    robots : Robots
        What moves (one robot for a run, every kept run of a sweep).
    size : tuple of int
        ``(width, height)`` pixels.

    Notes
    -----
    One robot leaves its whole trail and its inset shows its ``|e|``; a batch
    leaves trails of the last tenth of the run, and its inset shows the
    envelope of ``|e|`` (median, 5-95 % and min-max bands across robots).
    """

    def __init__(self, robots: Robots, size: tuple[int, int]) -> None:
        import matplotlib
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.collections import LineCollection, PolyCollection

        from .. import _style
        from .._style import COLOUR

        self.robots, self.t = robots, robots.t
        self.theta = np.unwrap(np.nan_to_num(robots.theta), axis=-1)
        n = robots.count
        self.batch = n > 1
        self.trail_window = (self.t[-1] - self.t[0]) / 10 if self.batch else math.inf
        with np.errstate(all="ignore"):
            d = np.maximum(robots.distance, 1e-16)
            self.distance = d[0] if not self.batch else np.nanmedian(d, axis=0)
        dpi = 100
        with matplotlib.rc_context({**_style.RC, "axes.grid": True}):
            from matplotlib.figure import Figure

            fig = Figure(figsize=(size[0] / dpi, size[1] / dpi), dpi=dpi)
            canvas = FigureCanvasAgg(fig)
            left, bottom = max(0.1, 66 / size[0]), max(0.1, 46 / size[1])  # room for the tick and axis labels
            ax = fig.add_axes((left, bottom, 0.96 - left, 0.96 - bottom))
            pad = 1.6 * float(np.max(robots.half_track))
            xs = np.concatenate([robots.x.ravel(), robots.x_d.ravel()])
            ys = np.concatenate([robots.y.ravel(), robots.y_d.ravel()])
            lo = float(np.nanmin(xs)) - pad, float(np.nanmin(ys)) - pad
            hi = float(np.nanmax(xs)) + pad, float(np.nanmax(ys)) + pad
            _equal_limits(ax, lo, hi, size)
            same = np.allclose(robots.x_d, robots.x_d[:1], equal_nan=True) and np.allclose(
                robots.y_d, robots.y_d[:1], equal_nan=True)  # fmt: skip
            paths = np.stack([robots.x_d[:1] if same else robots.x_d, robots.y_d[:1] if same else robots.y_d], axis=-1)
            ax.add_collection(LineCollection(list(paths), colors=COLOUR["desired"], linestyles="--", lw=0.9,
                                             alpha=1.0 if same else 0.3))  # fmt: skip
            ax.set_xlabel(_style.label("x"))
            ax.set_ylabel(_style.label("y"))
            alpha = 0.5 if not self.batch else max(0.15, 0.5 / math.sqrt(n))
            self.trails = LineCollection([], colors=COLOUR["run"], lw=1.6 if not self.batch else 0.7,
                                         alpha=0.7 if not self.batch else min(0.7, 3 * alpha), animated=True)  # fmt: skip
            self.points, = ax.plot([], [], "x", color=COLOUR["desired"], ms=8 if not self.batch else 4,
                                   mew=1.6 if not self.batch else 0.8, ls="", animated=True)  # fmt: skip
            # every robot's wheels, chassis and heading arrow in one collection, in that order (one draw a frame)
            from matplotlib.colors import to_rgba

            self.looks = (to_rgba("#222222"), to_rgba(COLOUR["run"], alpha), to_rgba("white"))
            self.widths = (0.4, 0.6, 0.5) if not self.batch else (0.2, 0.3, 0.2)
            # a crowd: one outline a robot (_crowd_bodies), without edges or antialiasing, for speed
            self.crowd = n > CROWD
            self.bodies = PolyCollection([], edgecolors="k", animated=True) if not self.crowd else \
                PolyCollection([], facecolors=[self.looks[1]], edgecolors="none", antialiaseds=False, animated=True)
            self._styled = -1  # the robot count the collection's colours are set for
            for artist in (self.trails, self.bodies):
                ax.add_collection(artist, autolim=False)
            from matplotlib.lines import Line2D
            from matplotlib.patches import Patch

            body = "robot (to scale)" if not self.batch else f"{n} robots (to scale)"
            handles = [Line2D([], [], color=COLOUR["desired"], ls="--", lw=0.9, label="desired path"),
                       Line2D([], [], color=COLOUR["desired"], marker="x", ls="", ms=7, mew=1.5, label="desired point"),
                       Line2D([], [], color=COLOUR["run"], lw=1.6, alpha=0.7, label="robot trail"),
                       Patch(fc=COLOUR["run"], ec="k", alpha=0.5, label=body)]  # fmt: skip
            ax.legend(handles=handles, loc="upper left", fontsize=7)
            inset = ax.inset_axes((0.64, 0.1, 0.33, 0.26))
            if self.batch:
                with np.errstate(all="ignore"):
                    low, p5, p95, high = np.nanpercentile(d, [0, 5, 95, 100], axis=0)
                inset.fill_between(self.t, low, high, color=COLOUR["distance"], alpha=0.15, lw=0)
                inset.fill_between(self.t, p5, p95, color=COLOUR["distance"], alpha=0.35, lw=0)
                title = r"$|e|$ (m): median, 5-95 %, range"
            else:
                title = r"$|e|$ (m)"
            inset.plot(self.t, self.distance, color=COLOUR["distance"], lw=0.9)
            _style.log_axis(inset)
            inset.set_xlim(self.t[0], self.t[-1])
            inset.tick_params(labelsize=7, pad=1)
            inset.set_title(title, fontsize=7, pad=2)
            inset.patch.set_alpha(0.85)
            self.now, = inset.plot([], [], "o", color=COLOUR["distance"], ms=4, animated=True)
            self.cursor = inset.axvline(0.0, color="0.3", lw=0.6, animated=True)
            canvas.draw()
            self.background = canvas.copy_from_bbox(fig.bbox)
        self.fig, self.canvas, self.ax, self.inset = fig, canvas, ax, inset
        bbox = inset.get_tightbbox(canvas.get_renderer()) or inset.get_window_extent()  # with its labels, from below
        self.inset_box = (bbox.x0, size[1] - bbox.y1, bbox.x1, size[1] - bbox.y0)  # left, top, right, bottom
        from matplotlib.colors import to_rgb

        run = tuple(int(round(255 * c)) for c in to_rgb(COLOUR["run"]))
        self.crowd_colours = run, tuple(int(0.6 * c) for c in run)  # fill, a darker outline
        self.crowd_alpha = int(round(255 * max(0.35, alpha)))
        self.size = size
        from matplotlib import font_manager
        from PIL import ImageFont

        # the time stamp is drawn by Pillow: matplotlib's text costs ~20 ms a frame, Pillow's ~0.1 ms
        self.font = ImageFont.truetype(font_manager.findfont("DejaVu Sans Mono"), max(11, size[1] // 40))
        self.stamp_at = (int(0.95 * size[0]), int(0.05 * size[1]))  # top right, in pixels from the top left

    def _at(self, t: float, values: np.ndarray) -> np.ndarray:
        """``values`` (N, T) at run time ``t`` by linear interpolation, shape (N,)."""
        ts = self.t
        k = int(np.clip(np.searchsorted(ts, t, side="right"), 1, len(ts) - 1))
        w = (t - ts[k - 1]) / (ts[k] - ts[k - 1])
        return values[:, k - 1] + min(max(w, 0.0), 1.0) * (values[:, k] - values[:, k - 1])

    def _draw_crowd(self, img, x, y, theta, b, xd, yd) -> None:  # noqa: ANN001
        """Each robot of a crowd as one outline (:func:`_crowd_bodies`) and its desired point, drawn by Pillow.

        matplotlib's Agg fills 1000 overlapping robots in about 0.1 s (blending every pixel of each); Pillow
        draws them opaque into one layer, laid over the frame at the bodies' alpha, in a few milliseconds.
        """
        from PIL import Image, ImageDraw

        h = self.size[1]
        to_px = self.ax.transData.transform
        outline = to_px(_crowd_bodies(x, y, theta, b).reshape(-1, 2)).reshape(len(x), 5, 2)
        outline[..., 1] = h - outline[..., 1]  # Pillow counts rows from the top
        inset = tuple(int(round(v)) for v in self.inset_box)
        kept = img.crop(inset)  # robots pass under the inset
        layer = Image.new("RGB", self.size)
        mask = Image.new("L", self.size, 0)
        draw, cover = ImageDraw.Draw(layer), ImageDraw.Draw(mask)
        fill, edge = self.crowd_colours
        for poly in outline.tolist():
            points = [tuple(p) for p in poly]
            draw.polygon(points, fill=fill, outline=edge)
            cover.polygon(points, fill=self.crowd_alpha, outline=255)
        img.paste(layer, (0, 0), mask)
        marks = to_px(np.stack([xd, yd], axis=-1))
        pen, arm = ImageDraw.Draw(img), max(2, h // 160)
        for px, py in marks.tolist():
            py = h - py
            pen.line((px - arm, py - arm, px + arm, py + arm), fill=(0, 0, 0))
            pen.line((px - arm, py + arm, px + arm, py - arm), fill=(0, 0, 0))
        img.paste(kept, inset[:2])

    def frame(self, t: float):  # noqa: ANN201
        """The frame at run time ``t`` as a Pillow RGB image of :attr:`size`."""
        from PIL import Image, ImageDraw

        r, ts = self.robots, self.t
        x, y, theta = self._at(t, r.x), self._at(t, r.y), self._at(t, self.theta)
        alive = np.isfinite(x) & np.isfinite(y)
        k = int(np.searchsorted(ts, t, side="right"))
        j = int(np.searchsorted(ts, t - self.trail_window, side="left"))
        trail_x = np.concatenate([r.x[alive, j:k], x[alive, None]], axis=1)
        trail_y = np.concatenate([r.y[alive, j:k], y[alive, None]], axis=1)
        self.canvas.restore_region(self.background)
        self.trails.set_segments(list(np.stack([trail_x, trail_y], axis=-1)))
        self.points.set_data(self._at(t, r.x_d)[alive], self._at(t, r.y_d)[alive])
        if not self.crowd:
            chassis, right, left, arrow = _bodies(x[alive], y[alive], theta[alive], r.half_track[alive],
                                                  r.wheel_radius[alive])  # fmt: skip
            # matplotlib's stubs omit the (N, k, 2) array its set_verts takes on a fast path (one array, no loop)
            self.bodies.set_verts(_quads(chassis, right, left, arrow))  # type: ignore[arg-type]
        n = int(alive.sum())
        if n != self._styled and not self.crowd:
            counts = (2 * n, n, n)
            self.bodies.set_facecolor([c for c, k in zip(self.looks, counts) for _ in range(k)])
            self.bodies.set_linewidth([w for w, k in zip(self.widths, counts) for _ in range(k)])
            self._styled = n
        d = float(np.exp(np.interp(t, ts, np.log(self.distance))))
        self.now.set_data([t], [d])
        self.cursor.set_xdata([t, t])
        for artist in (self.trails,) if self.crowd else (self.trails, self.bodies, self.points):
            self.ax.draw_artist(artist)
        self.inset.draw_artist(self.cursor)
        self.inset.draw_artist(self.now)
        img = Image.frombuffer("RGBA", self.size, self.canvas.buffer_rgba(), "raw", "RGBA", 0, 1).convert("RGB")
        if self.crowd:
            self._draw_crowd(img, x[alive], y[alive], theta[alive], r.half_track[alive],
                             self._at(t, r.x_d)[alive], self._at(t, r.y_d)[alive])  # fmt: skip
        text = f"t = {t:6.2f} s   |e| = {d:.1e} m" if not self.batch else \
            f"t = {t:6.2f} s\n{int(alive.sum())} robots, median |e| = {d:.1e} m"
        ImageDraw.Draw(img).multiline_text(self.stamp_at, text, fill=(0, 0, 0), font=self.font, anchor="ra",
                                           align="right")  # fmt: skip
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

    ``run_dir`` is a run's folder (``varipole run``) or a sweep's (``varipole sweep --save-trajectories N``:
    every kept run is drawn, see :func:`read_robots`).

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
    robots = read_robots(run_dir)
    if robots.t.size < 2:
        raise ScenarioError("DIR", f"{os.fspath(run_dir)!r}: the run has fewer than two samples; nothing moves.")
    writer = _mp4_writer(path, options) if options.fmt == "mp4" else None
    frames = Frames(robots, options.size)
    times = frame_times(float(robots.t[-1] - robots.t[0]), options.fps, options.speed) + robots.t[0]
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
