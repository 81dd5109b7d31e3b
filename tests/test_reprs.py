"""Short reprs and Jupyter's HTML views of results, scenarios and stability reports.

Oracles: the standard library's HTML parser (every tag closed, in order), the
metrics computed here from the result's own arrays, and the scenario's fields.
"""

from __future__ import annotations

from html.parser import HTMLParser

import numpy as np
import pytest

from varipole.scenarios import builtin
from varipole.spectral import check_stability

VOID = {"br"}


class _Balance(HTMLParser):
    def __init__(self):
        super().__init__()
        self.stack, self.text = [], []

    def handle_starttag(self, tag, attrs):
        if tag not in VOID:
            self.stack.append(tag)

    def handle_endtag(self, tag):
        assert self.stack and self.stack.pop() == tag, f"</{tag}> closes nothing open"

    def handle_data(self, data):
        self.text.append(data)


def _parse(page: str) -> str:
    p = _Balance()
    p.feed(page)
    p.close()
    assert p.stack == [], f"unclosed {p.stack}"
    return " ".join(p.text)


@pytest.fixture(scope="module")
def run():
    sc = builtin("paper-kinematic")
    return sc, sc.simulate()


def test_result_repr_is_one_short_line_with_the_worst_error(run):
    _, res = run
    text = repr(res)
    worst = np.hypot(res.signals["e1"], res.signals["e2"]).max()
    assert "\n" not in text and len(text) < 160 and f"{worst:.3g}" in text


def test_result_html_is_well_formed_and_shows_the_metrics(run):
    _, res = run
    text = _parse(res._repr_html_())
    d = np.hypot(res.signals["e1"], res.signals["e2"])
    assert f"{d.max():.3e}" in text and f"{np.sqrt(np.mean(d**2)):.3e}" in text
    assert "<svg" in res._repr_html_() and "polyline" in res._repr_html_()


def test_scenario_repr_and_html(run):
    sc, _ = run
    assert repr(sc) == "Scenario('paper-kinematic', kinematic on model, 20 s)"
    text = _parse(sc._repr_html_())
    for needle in ("3.75e-4*t**3", "(1 + 0.25*t)", "theta = -0.5", "half_track = 0.2"):
        assert needle in text


def test_stability_html_gives_the_verdict_and_numbers(run):
    sc, _ = run
    report = check_stability(sc.poles_x, 0.0, 20.0)
    text = _parse(report._repr_html_())
    assert ("NOT shown stable" not in text) == report.stable
    assert f"{report.min_separation:.4g}" in text
