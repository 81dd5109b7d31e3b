"""MkDocs build hook: the pages that are generated from the code, so they cannot drift from it.

* ``cli.md``: every sub-command's ``--help``, from ``varipole.cli._parser()``;
* ``scenario-format.md``: the README's "Scenario format" section (its TOML
  blocks are loaded by tests/test_readme.py) and, per table, the fields of
  the parameter dataclass that reads it, with their defaults from the code;
* ``gallery.md`` and its pictures: the examples are run at build time (the
  paper's Figs. 2-4, a run with actuator limits, a custom trajectory, an
  animation, a comparison against the ideal model when MuJoCo is installed);
* ``changelog.md``: CHANGELOG.md.
"""

from __future__ import annotations

import argparse
import dataclasses

import re
import sys
import tempfile
from pathlib import Path

from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))


def _cli_page() -> str:
    from varipole import cli

    parser = cli._parser()
    parts = ["# Command line\n", "Generated from the argument parser of `varipole` at build time.\n",
             "```text", parser.format_help().rstrip(), "```\n"]  # fmt: skip
    subs = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, sub in subs.choices.items():
        parts += [f"## `varipole {name}`\n", "```text", sub.format_help().rstrip(), "```\n"]
        nested = [a for a in sub._actions if isinstance(a, argparse._SubParsersAction)]
        for action in nested:
            for inner, p in action.choices.items():
                parts += [f"### `varipole {name} {inner}`\n", "```text", p.format_help().rstrip(), "```\n"]
    return "\n".join(parts)


def _readme_section(title: str) -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    start = text.index(f"## {title}")
    end = text.index("\n## ", start + 3)
    body = text[start:end].split("\n", 1)[1]
    body = re.sub(r"\]\(#[^)]*\)", "](index.md)", body)  # the README's own anchors are not pages here
    return re.sub(r"(?<!!)\[([^\]]*)\]\(([^)#]+)\)", _site_link, body)


def _site_link(m: re.Match) -> str:
    """A README link to a file of the repository: to its page if the site has one, else its name as text."""
    text, target = m.group(1), m.group(2)
    if re.match(r"[a-z]+:", target):  # http:, https:, mailto:
        return m.group(0)
    inside = target[len("docs/"):] if target.startswith("docs/") else None
    if inside and inside.endswith(".md") and (ROOT / "docs" / inside).is_file():
        return f"[{text}]({inside})"
    return text


def _fields_table(cls: type, table: str) -> str:
    rows = ["| key | default |", "|---|---|"]
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            default = repr(f.default)
        elif f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
            default = repr(f.default_factory())  # type: ignore[misc]
        else:
            default = "required"
        rows.append(f"| `{f.name}` | `{default}` |")
    doc = (cls.__doc__ or "").strip().split("\n\n")[0].replace("\n", " ")
    return f"### `[{table}]`: `{cls.__module__}.{cls.__name__}`\n\n{doc}\n\n" + "\n".join(rows) + "\n"


def _scenario_page() -> str:
    from varipole import scenarios
    from varipole.hardware import ControlSettings, Limits, SensorNoise
    from varipole.models import RobotParams

    keys = ", ".join(f"`{k}`" for k in sorted(scenarios._TOP_KEYS))
    tables = [(RobotParams, "robot"), (ControlSettings, "control"), (SensorNoise, "sensors"), (Limits, "limits")]
    return "\n".join([
        "# Scenario format\n",
        "A scenario is one TOML file. This page is generated at build time: the annotated format below is the "
        "README's (whose blocks the test suite loads), the key lists are read from the code.\n",
        f"Top-level keys the loader accepts: {keys}.\n",
        _readme_section("Scenario format (TOML)"),
        "## The tables' fields, from the code\n",
        *[_fields_table(cls, name) for cls, name in tables],
    ])  # fmt: skip


def _gallery(config) -> tuple[str, dict[str, bytes]]:  # noqa: ANN001
    from varipole import _style, plots
    from varipole.export import write_run
    from varipole.pictures.animate import AnimationOptions, write_animation
    from varipole.scenarios import builtin, from_dict

    files: dict[str, bytes] = {}

    def keep(figs: dict, prefix: str) -> list[str]:
        names = []
        with tempfile.TemporaryDirectory() as tmp:
            for path in _style.save(figs, Path(tmp), ["svg"]):
                files[f"gallery/{prefix}{path.name}"] = path.read_bytes()
                names.append(f"gallery/{prefix}{path.name}")
        return names

    k, d = builtin("paper-kinematic"), builtin("paper-dynamic")
    rk, rd = k.simulate(), d.simulate()
    page = ["# Gallery\n", "Every picture on this page is drawn when the site is built, by the code shown.\n",
            "## The paper's simulations (Figs. 2-4)\n",
            "```python\nfrom varipole import plots\nfrom varipole.scenarios import builtin\n\n"
            "rk = builtin(\"paper-kinematic\").simulate()\nrd = builtin(\"paper-dynamic\").simulate()\n"
            "figs = plots.paper_figures(rk, rd)   # fig2: paths (a), (b); fig3, fig4: errors and controls\n```\n"]  # fmt: skip
    for name in keep(plots.paper_figures(rk, rd), "paper-"):
        page.append(f"![{name}]({name})\n")
    lim = builtin("paper-dynamic-limits")
    rl = lim.simulate()
    page += ["## Actuator limits\n", "`varipole run paper-dynamic-limits` draws each limited command against "
             "its limit:\n"]  # fmt: skip
    for name in keep({"limits": plots.limits_figure(rl, lim)}, "paper-dynamic-limits-"):
        page.append(f"![{name}]({name})\n")
    circle = from_dict({"name": "circle", "model": "kinematic", "duration": 12.0,
                        "trajectory": {"x": "0.5*sin(0.5*t)", "y": "0.5 - 0.5*cos(0.5*t)"},
                        "poles": {"x": ["-1.5", "-2"]}, "initial": {"x": 0.1, "y": -0.1, "theta": 0.5, "v": 0.1}})  # fmt: skip
    rc = circle.simulate()
    page += ["## A custom trajectory\n", "```python\nfrom varipole.scenarios import from_dict\n\n"
             "circle = from_dict({\"name\": \"circle\", \"model\": \"kinematic\", \"duration\": 12.0,\n"
             "    \"trajectory\": {\"x\": \"0.5*sin(0.5*t)\", \"y\": \"0.5 - 0.5*cos(0.5*t)\"},\n"
             "    \"poles\": {\"x\": [\"-1.5\", \"-2\"]}, \"initial\": {\"x\": 0.1, \"y\": -0.1, \"theta\": 0.5, \"v\": 0.1}})\n"
             "result = circle.simulate()\n```\n"]  # fmt: skip
    for name in keep(plots.run_figures(circle, rc), "circle-"):
        page.append(f"![{name}]({name})\n")
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        write_run(run, circle, rc)
        write_animation(run, Path(tmp) / "circle.gif", AnimationOptions(fps=8, speed=2, size=(480, 360)))
        files["gallery/circle.gif"] = (Path(tmp) / "circle.gif").read_bytes()
    page += ["## An animation\n", "`varipole animate DIR --fps 8 --speed 2 --size 480x360` of that run:\n",
             "![circle animation](gallery/circle.gif)\n"]
    return "\n".join(page), files


def on_files(files, config):  # noqa: ANN001, ANN201
    """Add the generated pages and pictures to the site."""
    gallery, pictures = _gallery(config)
    pages = {"cli.md": _cli_page(), "scenario-format.md": _scenario_page(), "gallery.md": gallery,
             "changelog.md": (ROOT / "CHANGELOG.md").read_text(encoding="utf-8")}  # fmt: skip
    for name, text in pages.items():
        files.append(File.generated(config, name, content=text))
    for name, data in pictures.items():
        files.append(File.generated(config, name, content=data))
    return files


