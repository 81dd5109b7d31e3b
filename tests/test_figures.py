"""The run figures: files that decode and are not blank, the points a reviewer checks, the forked drawing.

Oracles: Pillow's PNG decoder and the standard library's XML parser (a
broken file fails them), pixel counts of each quantity's colour (a panel
whose line is missing has none), and the figure objects' own axes (log
scale, limits, legend texts) against the rules the issue states: the
exactness ``|e| < 1e-10 m`` visible, a start-up spike off scale, no raw
signal names, one colour per quantity.
"""

from __future__ import annotations

import os
import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest

pytest.importorskip("matplotlib")
from PIL import Image  # noqa: E402  (matplotlib needs Pillow)

from varipole import _drawing, _style, plots  # noqa: E402
from varipole.scenarios import builtin  # noqa: E402


@pytest.fixture(scope="module")
def kinematic():
    sc = builtin("paper-kinematic")
    return sc, sc.simulate()


@pytest.fixture(scope="module")
def dynamic():
    sc = builtin("paper-dynamic")
    return sc, sc.simulate()


@pytest.fixture(scope="module")
def saved(kinematic, tmp_path_factory):
    folder = tmp_path_factory.mktemp("figures")
    sc, res = kinematic
    plots.save_run_figures(folder, sc, res)
    return folder


def _rgb(hex_colour: str) -> np.ndarray:
    return np.array([int(hex_colour[i : i + 2], 16) for i in (1, 3, 5)])


def _pixels_near(png, colour: str, tol: int = 40) -> int:
    img = np.asarray(Image.open(png).convert("RGB"), dtype=np.int16)
    return int((np.abs(img - _rgb(colour)).max(axis=-1) < tol).sum())


def test_every_png_decodes_and_is_not_blank(saved):
    for png in sorted(saved.glob("*.png")):
        with Image.open(png) as img:
            img.verify()
        img = np.asarray(Image.open(png).convert("L"))
        assert min(img.shape) > 300, png.name
        ink = (img < 200).mean()
        assert 0.01 < ink < 0.5, f"{png.name}: {ink:.3%} of the pixels are dark"


def test_each_quantity_is_drawn_in_its_colour(saved):
    for key in ("e1", "e2", "distance", "v", "omega"):
        assert _pixels_near(saved / "signals.png", _style.COLOUR[key], tol=30) > 200, key
    assert _pixels_near(saved / "path.png", _style.COLOUR["run"], tol=60) > 500


def test_every_svg_parses_and_keeps_its_text(saved):
    for svg in sorted(saved.glob("*.svg")):
        root = ET.parse(svg).getroot()
        assert root.tag.endswith("svg")
        texts = " ".join(t.text or "" for t in root.iter() if t.tag.endswith("text"))
        assert re.search(r"\b0\.0\b", texts), f"{svg.name}: no tick labels as text"
    legend = " ".join(t.text or "" for t in ET.parse(saved / "path.svg").getroot().iter() if t.tag.endswith("text"))
    assert {"desired", "start", "end"} <= set(legend.split())


def test_the_log_panel_shows_the_exactness(kinematic):
    sc, res = kinematic
    fig = plots.signals_figure(res, sc.model)
    ax = fig.axes[1]
    assert ax.get_yscale() == "log"
    assert ax.get_ylim()[0] < 1e-10 < 0.1 < ax.get_ylim()[1]


def test_a_start_up_spike_is_drawn_off_scale_with_its_value(dynamic):
    sc, res = dynamic
    fig = plots.signals_figure(res, sc.model)
    spike = float(np.max(np.abs(res.signals["u2bar"])))
    ax = fig.axes[3]
    assert max(abs(v) for v in ax.get_ylim()) < spike / 3
    assert any("off scale" in t.get_text() and f"{spike:.3g}" in t.get_text() for t in ax.texts)


def test_no_title_and_no_raw_names(kinematic, dynamic):
    for sc, res in (kinematic, dynamic):
        for fig in plots.run_figures(sc, res).values():
            assert not fig.get_suptitle()
            for ax in fig.axes:
                words = [ax.get_xlabel(), ax.get_ylabel()]
                legend = ax.get_legend()
                words += [t.get_text() for t in legend.get_texts()] if legend else []
                for w in words:
                    assert not re.search(r"_", re.sub(r"\$[^$]*\$", "", w)), f"raw name {w!r}"
                    assert "SI" not in w.split()


def test_axis_labels_carry_units(kinematic):
    sc, res = kinematic
    for fig in plots.run_figures(sc, res).values():
        for ax in fig.axes:
            for text in (ax.get_xlabel(), ax.get_ylabel()):
                if text:
                    assert re.search(r"\([^)]*\)$", text), f"no unit in {text!r}"


def test_limits_figure_only_for_a_run_with_limits(kinematic):
    sc, res = kinematic
    assert "limits" not in plots.run_figures(sc, res)
    limited = builtin("paper-dynamic-limits")
    assert plots.has_limits(limited)


def test_one_colour_per_run_in_the_comparison(kinematic, dynamic):
    """The ideal-model run keeps its colour in every panel, and nothing else wears it."""
    sc, res = kinematic
    fig = plots.comparison_figure(res, res)
    ideal = _style.COLOUR["ideal"]
    for ax in fig.axes:
        for line in ax.get_lines():
            if line.get_label() == "ideal model":
                assert line.get_color() == ideal
            elif not line.get_label().startswith("_"):
                assert line.get_color() != ideal, line.get_label()


def test_pdf_on_request(kinematic, tmp_path):
    sc, res = kinematic
    written = _style.save({"path": plots.path_figure(res)}, tmp_path, formats=("pdf",))
    assert [p.name for p in written] == ["path.pdf"]
    assert all(p.read_bytes()[:5] == b"%PDF-" for p in written)


def test_run_pdf_adds_a_pdf_of_each_figure(tmp_path):
    from varipole.cli import main

    out = tmp_path / "out"
    assert main(["run", "paper-kinematic", "--out", str(out), "--pdf"]) == 0
    pdfs = sorted((out / "figures").glob("*.pdf"))
    assert [p.name for p in pdfs] == ["path.pdf", "signals.pdf"]
    assert all(p.read_bytes()[:5] == b"%PDF-" for p in pdfs)


@pytest.fixture
def fork(monkeypatch):
    monkeypatch.setenv("VARIPOLE_DRAW", "fork")


@pytest.mark.skipif(not hasattr(os, "fork"), reason="the forked drawing needs os.fork")
def test_the_forked_drawing_writes_the_same_files(kinematic, saved, tmp_path, fork):
    sc, res = kinematic
    save = _drawing.early_figures(sc)
    written = save(tmp_path, sc, res)
    assert sorted(p.name for p in written) == sorted(p.name for p in saved.iterdir())
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in saved.iterdir())
    for p in written:
        assert p.stat().st_size > 1000
        if p.suffix == ".png":
            assert Image.open(p).size == Image.open(saved / p.name).size


@pytest.mark.skipif(not hasattr(os, "fork"), reason="the forked drawing needs os.fork")
def test_a_drawing_process_never_asked_exits(kinematic, fork):
    sc, _ = kinematic
    save = _drawing.early_figures(sc)
    pid = save.pid
    save._done()  # what garbage collection does when the run failed
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)


@pytest.mark.skipif(not hasattr(os, "fork"), reason="the forked drawing needs os.fork")
def test_a_failure_in_the_drawing_process_is_raised(kinematic, tmp_path, fork):
    sc, _ = kinematic
    save = _drawing.early_figures(sc)
    with pytest.raises(RuntimeError, match="drawing the figures failed"):
        save(tmp_path, sc, {"not": "a result"})


def test_drawing_is_inline_unless_forks_are_asked_for(kinematic, monkeypatch):
    monkeypatch.delenv("VARIPOLE_DRAW", raising=False)
    assert _drawing.early_figures(kinematic[0]) is plots.save_run_figures
