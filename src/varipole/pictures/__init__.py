"""Pictures of a finished run: an animation (:mod:`~varipole.pictures.animate`) and a one-file HTML
report (:mod:`~varipole.pictures.report`).

Both read a folder ``varipole run`` wrote (``trajectory.csv``,
``summary.json``, ``figures/``) and need nothing of the run's scenario:
a run made on another machine or by another version can be animated and
reported. matplotlib is imported only when a picture is drawn; MP4 needs
``imageio-ffmpeg`` (``pip install 'varipole[video]'``, whose wheel ships
an ffmpeg binary).
"""

from __future__ import annotations

__all__ = ["animate", "report"]
