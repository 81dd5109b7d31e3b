"""The one look of every varipole figure: colours per quantity, typeset labels with units, sizes, saving.

Only the figure modules import this (it imports matplotlib). A quantity has
the same colour and the same label in every panel and every figure: the
desired path is black and dashed, the run blue, the ideal-model run orange;
``e1`` and ``e2``, each control signal and each wheel have colours of their
own (Paul Tol's colour-blind-safe "bright" and "vibrant" sets), and a limit
is a grey dashed line.

Figures are made with :class:`matplotlib.figure.Figure` directly (no
pyplot state machine, no GUI backend) and laid out with fixed margins in
inches, which is several times cheaper than constrained layout and keeps
the panels of every figure the same size.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib
from matplotlib.figure import Figure

if TYPE_CHECKING:
    from matplotlib.typing import RcKeyType  # matplotlib >= 3.9 names the keys; the run does not need it

__all__ = ["RC", "COLOUR", "LABEL", "NAME", "label", "colour", "figure", "panel_letter", "place_labels", "log_axis",
           "save", "FORMATS", "ALL_FORMATS"]

#: The formats every figure is written in, and those that can be asked for.
FORMATS = ("png", "svg")
ALL_FORMATS = ("png", "svg", "pdf")

#: matplotlib settings of every figure (applied with ``matplotlib.rc_context``).
RC: dict[RcKeyType, Any] = {
    "font.family": "serif",
    "font.serif": ["DejaVu Serif"],
    "mathtext.fontset": "dejavuserif",
    "font.size": 9.0,
    "axes.titlesize": 9.0,
    "axes.labelsize": 9.0,
    "legend.fontsize": 8.0,
    "xtick.labelsize": 8.0,
    "ytick.labelsize": 8.0,
    "axes.linewidth": 0.7,
    "lines.linewidth": 1.3,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "grid.linewidth": 0.5,
    "legend.frameon": False,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "xtick.direction": "in",
    "ytick.direction": "in",
    "svg.fonttype": "none",  # text stays text in the SVG: editable, searchable, small
    "pdf.fonttype": 42,  # TrueType in the PDF (journals refuse Type 3)
    "savefig.dpi": 150,  # PNG for screens; SVG and PDF are the formats for print
    "axes.formatter.limits": (-3, 4),
    "axes.formatter.use_mathtext": False,  # plain tick labels: mathtext costs ~15 ms per distinct label
}

_TOL = {"blue": "#0077BB", "orange": "#EE7733", "cyan": "#33BBEE", "magenta": "#EE3377", "teal": "#009988",
        "red": "#CC3311", "purple": "#AA3377", "green": "#228833", "yellow": "#CCBB44", "grey": "#777777"}  # fmt: skip

#: One colour per quantity, the same in every panel.
COLOUR = {
    "desired": "#000000",
    "run": _TOL["blue"],
    "ideal": _TOL["orange"],
    "e1": _TOL["cyan"],
    "e2": _TOL["magenta"],
    "distance": _TOL["blue"],
    "v": _TOL["teal"],
    "omega": _TOL["red"],
    "a": _TOL["teal"],
    "u2bar": _TOL["red"],
    "right": _TOL["purple"],
    "left": _TOL["green"],
    "lateral": _TOL["yellow"],
    "pole_scale": "#444444",
    "limit": _TOL["grey"],
    "tolerance": _TOL["red"],
}

#: Typeset label (symbol and unit) of each quantity.
LABEL = {
    "t": r"time $t$ (s)",
    "x": r"$x$ (m)",
    "y": r"$y$ (m)",
    "e1": r"$e_1$ (m)",
    "e2": r"$e_2$ (m)",
    "errors": r"tracking errors $e_1$, $e_2$ (m)",
    "distance": r"distance $|e|$ (m)",
    "v": r"speed $v$ (m/s)",
    "omega": r"turn rate $\omega$ (rad/s)",
    "a": r"$\bar u_1$ (m/s$^2$)",
    "u2bar": r"$\bar u_2$ (rad/s$^2$)",
    "tau_r": r"right wheel torque $\tau_r$ (N m)",
    "tau_l": r"left wheel torque $\tau_l$ (N m)",
    "torque": r"wheel torque $\tau$ (N m)",
    "wheel_speed": r"wheel speed $\dot\varphi$ (rad/s)",
    "linear_acceleration": r"$\dot v$ (m/s$^2$)",
    "angular_acceleration": r"$\dot\omega$ (rad/s$^2$)",
    "pole_scale": r"pole scale $\sigma$ (1)",
    "slip": r"slip speed (mm/s)",
}

#: Legend names of the quantities (short, typeset).
NAME = {"e1": "$e_1$", "e2": "$e_2$", "right": "right wheel", "left": "left wheel", "tau_r": r"$\tau_r$",
        "tau_l": r"$\tau_l$", "slip_r": "right wheel, along", "slip_l": "left wheel, along",
        "slip_lateral": "axle, sideways", "v": "$v$", "omega": r"$\omega$"}  # fmt: skip


def label(key: str) -> str:
    """The typeset axis label of quantity ``key`` (the key itself if it has none)."""
    return LABEL.get(key, key)


def colour(key: str) -> str:
    """The colour of quantity ``key`` (grey if it has none)."""
    return COLOUR.get(key, COLOUR["limit"])


def figure(rows: int, cols: int, *, panel: tuple[float, float] = (3.0, 1.9), left: float = 0.62,
           right: float = 0.12, bottom: float = 0.45, top: float = 0.12, wspace: float = 0.62,
           hspace: float = 0.4, sharex: bool = False) -> tuple[Figure, list]:  # fmt: skip
    """A figure of ``rows x cols`` panels of ``panel`` = (width, height) inches, margins in inches.

    Returns the figure and its axes row by row (a flat list). The margins are
    fixed (no layout engine runs at save time); ``wspace``/``hspace`` are the
    gaps between panels in inches (room for the tick and axis labels).
    """
    w = left + right + cols * panel[0] + (cols - 1) * wspace
    h = bottom + top + rows * panel[1] + (rows - 1) * hspace
    with matplotlib.rc_context(RC):
        fig = Figure(figsize=(w, h))
        axes = fig.subplots(rows, cols, squeeze=False, sharex=sharex,
                            gridspec_kw=dict(left=left / w, right=1 - right / w, bottom=bottom / h, top=1 - top / h,
                                             wspace=wspace / panel[0], hspace=hspace / panel[1]))  # fmt: skip
    from matplotlib.ticker import MaxNLocator

    for ax in axes.flat:  # at most 6 labelled ticks an axis: readable, and each tick label costs text layout
        ax.xaxis.set_major_locator(MaxNLocator(nbins=5, steps=[1, 2, 2.5, 5, 10]))
        ax.yaxis.set_major_locator(MaxNLocator(nbins=5, steps=[1, 2, 2.5, 5, 10]))
    return fig, list(axes.flat)


def panel_letter(ax, letter: str, caption: str = "") -> None:  # noqa: ANN001
    """The panel's letter, "(a)", and a caption at its top left above the axes, as in the paper.

    A text at a fixed place (not a title, whose place matplotlib works out
    from the tick labels at every save).
    """
    text = f"({letter})" + (f" {caption}" if caption else "")
    ax.annotate(text, (0.0, 1.0), xycoords="axes fraction", xytext=(0, 4), textcoords="offset points", ha="left",
                va="bottom", fontsize=RC["axes.titlesize"])  # fmt: skip


def place_labels(fig: Figure, *, x: float = 0.27, y: float = 0.5) -> None:
    """Put every axis label ``x`` inches below and ``y`` inches left of its panel, fixed.

    matplotlib would otherwise place each label from its panel's (and shared
    panels') tick-label boxes at every save: text layout that costs more than
    drawing the figure. The margins of :func:`figure` leave the room.
    """
    w, h = fig.get_size_inches()
    for ax in fig.axes:
        box = ax.get_position()
        ax.xaxis.set_label_coords(0.5, -x / (box.height * h))
        ax.yaxis.set_label_coords(-y / (box.width * w), 0.5)


def log_axis(ax) -> None:  # noqa: ANN001
    """Make the y axis logarithmic, labelled every few decades (plain-text labels; no minor ticks: over
    15 decades they are a grey smear, and each costs a drawn tick)."""
    from matplotlib.ticker import LogLocator, NullFormatter, NullLocator

    ax.set_yscale("log")
    ax.yaxis.set_major_locator(LogLocator(base=10, numticks=6))
    ax.yaxis.set_major_formatter(LogTicks())
    ax.yaxis.set_minor_locator(NullLocator())
    ax.yaxis.set_minor_formatter(NullFormatter())


class LogTicks:
    """Tick labels of a log axis as plain text with Unicode superscripts (10⁻¹³): no mathtext to parse."""

    _SUP = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")

    def __call__(self, value: float, pos=None) -> str:  # noqa: ANN001
        import math

        if not value > 0:
            return ""
        k = math.log10(value)
        return f"10{str(round(k)).translate(self._SUP)}" if abs(k - round(k)) < 1e-9 else ""


def save(figs: dict[str, Figure], folder: Path, formats: Iterable[str] = FORMATS) -> list[Path]:
    """Save each figure as ``folder/<name>.<fmt>`` once per format; the files written.

    PNG is written with a fast zlib level (the figures are line art: the
    files are barely larger, the saving several times quicker).
    """
    written = []
    with matplotlib.rc_context(RC):
        for name, fig in figs.items():
            for fmt in formats:
                p = Path(folder) / f"{name}.{fmt}"
                kwargs = {"pil_kwargs": {"compress_level": 1}} if fmt == "png" else {}
                if fmt == "pdf":
                    kwargs = {"metadata": {"Creator": "varipole", "CreationDate": None}}
                elif fmt == "svg":
                    kwargs = {"metadata": {"Date": None}}
                fig.savefig(p, format=fmt, dpi=RC["savefig.dpi"] if fmt == "png" else "figure", **kwargs)
                written.append(p)
    return written
