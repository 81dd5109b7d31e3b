"""Offscreen frames of a MuJoCo run, written as a GIF: the body on its trail and the desired path, a time stamp, a legend."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._errors import ScenarioError, SimulationError
from .._numbers import real
from ._body import _mujoco

Array = NDArray[np.float64]


#: The colours of the lines drawn into the scene (RGBA, 0-1), named as the legend names them.
DESIRED_RGBA, TRAIL_RGBA = (0.1, 0.1, 0.1, 1.0), (0.85, 0.2, 0.1, 1.0)


def _rgb(rgba: tuple[float, ...]) -> tuple[int, int, int]:
    return int(round(255 * rgba[0])), int(round(255 * rgba[1])), int(round(255 * rgba[2]))


class Frames:
    """Offscreen frames of a run, from above and behind, with the desired path drawn; written as a GIF.

    Each frame carries the simulated time (top left) and a legend of the
    lines (bottom left: the desired path, the robot's trail), drawn by Pillow
    on the rendered image.
    """

    def __init__(self, path: Path, fps: float, size: tuple[int, int], *, dt: float, desired: Array,
                 half_track: float) -> None:  # fmt: skip
        if path.suffix.lower() != ".gif":
            raise ScenarioError("video", f"must be a path ending in .gif; got {str(path)!r}.")
        real(fps, "fps", positive=True, high=1 / dt, unit=" Hz (1/dt)")
        height, width = size
        if not (0 < height <= 960 and 0 < width <= 1280):
            raise ScenarioError("size", f"must be (height, width) within (960, 1280) pixels; got {size!r}.")
        self.path, self.size = path, (int(height), int(width))
        self.every = max(1, round(1.0 / (fps * dt)))
        self.duration_ms = 1000.0 * self.every * dt
        self.desired = np.asarray(desired, dtype=float)  # (N, 2)
        lo, hi = self.desired.min(axis=0), self.desired.max(axis=0)
        self.lookat = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, 0.0])
        self.distance = 1.6 * max(float(np.max(hi - lo)), 4 * half_track)
        self.trail: list[Array] = []
        self.images: list[Any] = []
        self.renderer: Any = None

    def frame_bytes(self, steps: int) -> int:
        """Memory of the frames of a run of ``steps`` physics steps, bytes (one palette byte per pixel)."""
        return (steps // self.every + 1) * self.size[0] * self.size[1]

    def capture(self, robot: Any, i: int) -> None:
        """Render frame ``i`` (a physics step count) of ``robot``, a :class:`MujocoRobot`, if it is due."""
        if i % self.every:
            return
        mujoco = _mujoco()
        if self.renderer is None:
            try:
                self.renderer = mujoco.Renderer(robot.mj_model, *self.size)
            except Exception as exc:  # MuJoCo raises several kinds when no GL context can be made
                raise SimulationError(
                    f"rendering needs an OpenGL context ({type(exc).__name__}: {exc}); headless, install Mesa's "
                    "EGL (apt-get install libegl1 libgl1-mesa-dri) and set MUJOCO_GL=egl before mujoco is imported."
                ) from None
            self.camera = mujoco.MjvCamera()
            self.camera.lookat[:] = self.lookat
            self.camera.distance, self.camera.azimuth, self.camera.elevation = self.distance, 90.0, -55.0
        self.trail.append(robot.state()[:2].copy())
        self.renderer.update_scene(robot.mj_data, self.camera)
        scene = self.renderer.scene
        for points, rgba in ((self.desired, DESIRED_RGBA), (self.trail, TRAIL_RGBA)):
            for a, b in zip(points[:-1], points[1:]):
                if scene.ngeom >= scene.maxgeom:
                    break
                geom = scene.geoms[scene.ngeom]
                mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3), np.eye(3).ravel(),
                                    np.array(rgba, dtype=np.float32))  # fmt: skip
                mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_LINE, 3.0, np.array([a[0], a[1], 0.002]),
                                     np.array([b[0], b[1], 0.002]))  # fmt: skip
                scene.ngeom += 1
        from PIL import Image

        img = self._annotate(Image.fromarray(self.renderer.render()), robot.time)
        self.images.append(img.convert("P", palette=Image.Palette.ADAPTIVE))

    def _annotate(self, img: Any, t: float) -> Any:
        """``img`` (a Pillow RGB image) with the time stamp ``t`` (s) and the legend drawn on it."""
        from PIL import ImageDraw, ImageFont

        height, _ = self.size
        font = ImageFont.load_default(size=max(9, height // 24))
        draw = ImageDraw.Draw(img)
        pad = max(2, height // 80)
        stamp = f"t = {t:5.2f} s"
        box = draw.textbbox((2 * pad, 2 * pad), stamp, font=font)
        draw.rectangle((box[0] - pad, box[1] - pad, box[2] + pad, box[3] + pad), fill=(255, 255, 255))
        draw.text((2 * pad, 2 * pad), stamp, fill=(0, 0, 0), font=font)
        entries = (("desired path", DESIRED_RGBA), ("robot trail", TRAIL_RGBA))
        line_h = font.getbbox("Ag")[3] + pad
        sample = 3 * line_h // 2  # the length of each line's sample
        width = max(draw.textlength(name, font=font) for name, _ in entries) + sample + 3 * pad
        top = height - 2 * pad - len(entries) * line_h - pad
        draw.rectangle((pad, top, pad + width, height - 2 * pad), fill=(255, 255, 255), outline=(90, 90, 90))
        for k, (name, rgba) in enumerate(entries):
            y = top + pad + k * line_h
            mid = y + line_h // 2
            draw.line((2 * pad, mid, 2 * pad + sample, mid), fill=_rgb(rgba), width=max(2, height // 120))
            draw.text((3 * pad + sample, y), name, fill=(0, 0, 0), font=font)
        return img

    def write(self) -> None:
        """Write the GIF (creating its folder)."""
        if self.renderer is not None:
            self.renderer.close()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        first, *rest = self.images
        first.save(self.path, save_all=True, append_images=rest, duration=self.duration_ms, loop=0)
