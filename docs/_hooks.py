"""MkDocs build hook: the pages that are generated from the code, so they cannot drift from it.

* ``cli.md``: every sub-command's ``--help``, from ``varipole.cli._parser()``;
* ``scenario-format.md``: the README's "Scenario format" section (its TOML
  blocks are loaded by tests/test_readme.py) and, per table, the fields of
  the parameter dataclass that reads it, with their defaults from the code;
* ``gallery.md`` and its pictures: the examples are run at build time (the
  paper's Figs. 2-4, a run with actuator limits, a custom trajectory, an
  animation, baseline controllers, a batch of 1000 robots and a sweep's
  animation, a MuJoCo run against the ideal model when MuJoCo is installed);
* ``changelog.md``: CHANGELOG.md.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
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
    page += _baselines_example(keep)
    page += _batch_example(keep, files)
    page += _mujoco_example(keep, files)
    return "\n".join(page), files


def _run(code: str) -> dict:
    """Execute an example's code (the text the page shows) in a fresh namespace; its names afterwards."""
    names: dict = {"__name__": "gallery"}
    exec(compile(code, "<gallery example>", "exec"), names)  # noqa: S102 - the page's own example code
    return names


def _shown(code: str, lang: str = "python") -> str:
    return f"```{lang}\n{code.strip()}\n```\n"


BASELINES = """
from varipole import plots
from varipole.baselines import baseline_suite
from varipole.scenarios import builtin
from varipole.simulation import simulate

scenario = builtin("paper-kinematic")
y0, c0 = scenario.initial_state()
results = {}
for name, controller in baseline_suite(scenario).items():  # tuned to the same speed by documented rules
    flat = name.endswith("-poles")                          # the flatness laws start from [initial]'s v(0)
    results[name] = simulate(scenario.plant(), controller, y0, c0 if flat else None,
                             duration=scenario.duration, dt=scenario.dt, sample_dt=scenario.sample_dt)
paths = plots.path_figure(list(results.values()), names=list(results))

from matplotlib.figure import Figure
import numpy as np

errors = Figure(figsize=(6.4, 2.6), layout="constrained")
ax = errors.subplots()
for name, r in results.items():
    ax.semilogy(r.t, np.maximum(np.hypot(r.signals["e1"], r.signals["e2"]), 1e-16), label=name)
ax.set(xlabel="time $t$ (s)", ylabel="distance $|e|$ (m)", ylim=(1e-16, 1))
ax.legend(fontsize=8, ncols=2)
"""


def _baselines_example(keep) -> list[str]:  # noqa: ANN001
    names = _run(BASELINES)
    page = ["## Against baseline controllers\n",
            "The variable-pole law of `paper-kinematic` against the same law with its poles frozen at t = 0, "
            "Kanayama's law and an LTV-LQR (the set `varipole compare` runs), each tuned to the same speed "
            "(see `varipole.baselines`):\n", _shown(BASELINES)]  # fmt: skip
    for name in keep({"paths": names["paths"], "errors": names["errors"]}, "baselines-"):
        page.append(f"![{name}]({name})\n")
    return page


BATCH = """
import numpy as np
from matplotlib.figure import Figure
from varipole.scenarios import builtin, from_dict
from varipole.simulation import simulate

scenario = from_dict(dict(builtin("paper-kinematic").source, name="crowd", duration=10.0))
y0, c0 = scenario.initial_state()
rng = np.random.default_rng(16)                                     # the draws' seed
starts = y0 + rng.normal(0.0, [0.1, 0.1, 0.3], size=(1000, 3))      # x, y (m), theta (rad) of 1000 robots
result = simulate(scenario.plant(), scenario.controller(), starts, c0, duration=scenario.duration,
                  dt=scenario.dt, sample_dt=scenario.sample_dt, signals=False)  # one batch call
e = np.maximum(np.hypot(result.signals["e1"], result.signals["e2"]), 1e-16)     # (1000, T), m
low, p5, median, p95, high = np.percentile(e, [0, 5, 50, 95, 100], axis=0)

fig = Figure(figsize=(9.0, 3.2), layout="constrained")
paths, env = fig.subplots(1, 2, width_ratios=[1, 1.3])
for y in result.y[:100]:                                            # 100 of the paths
    paths.plot(y[:, 0], y[:, 1], lw=0.5, alpha=0.4, color="C0")
z = scenario.trajectory(result.t)
paths.plot(z[:, 0], z[:, 1], "k--", lw=1.0, label="desired path")
paths.set(xlabel="$x$ (m)", ylabel="$y$ (m)", aspect="equal", title="(a) 100 of the 1000 paths")
paths.legend(fontsize=8, loc="lower right")
env.fill_between(result.t, low, high, alpha=0.2, lw=0, color="C0", label="range")
env.fill_between(result.t, p5, p95, alpha=0.4, lw=0, color="C0", label="5-95 %")
env.semilogy(result.t, median, color="C0", label="median")
env.set(xlabel="time $t$ (s)", ylabel="distance $|e|$ (m)", title="(b) the envelope of $|e|$ over 1000 robots")
env.legend(fontsize=8)
"""

CROWD = """
base = "paper-kinematic"
runs = 200
seed = 16
[axes."initial.across"]     # m, start offset across the desired path
normal = [0.0, 0.15]
[axes."initial.heading"]    # rad, heading offset
normal = [0.0, 0.3]
"""


def _batch_example(keep, files: dict[str, bytes]) -> list[str]:  # noqa: ANN001
    from varipole.cli import main
    from varipole.pictures.animate import AnimationOptions, write_animation

    names = _run(BATCH)
    page = ["## A batch of robots\n",
            "One `simulate` call runs 1000 robots from noisy initial states (a batch axis on `y0`); "
            "the figure is their paths and the envelope of their distance to the desired point:\n",
            _shown(BATCH)]  # fmt: skip
    for name in keep({"envelope": names["fig"]}, "batch-"):
        page.append(f"![{name}]({name})\n")
    sweep_page = ["A sweep keeps each run's trajectory with `--save-trajectories N`, and `varipole animate` draws "
                  "every robot of it (here 200, with their envelope of `|e|` in the inset):\n", _shown(CROWD, "toml"),
                  _shown("varipole sweep crowd.toml --save-trajectories 25 --out crowd\n"
                         "varipole animate crowd --fps 8 --speed 2 --size 480x360", "bash")]  # fmt: skip
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        return page + sweep_page + ["(pyarrow, which sweeps need, is not installed where this site was built: "
                                    "`pip install \".[docs,sweep]\"`.)\n"]  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "crowd.toml").write_text(CROWD, encoding="utf-8")
        sweep = Path(tmp) / "crowd"
        with contextlib.redirect_stdout(io.StringIO()):  # the sweep's summary table
            code = main(["--quiet", "sweep", str(Path(tmp) / "crowd.toml"), "--out", str(sweep),
                         "--save-trajectories", "25", "--no-plots"])  # fmt: skip
        if code != 0:
            raise RuntimeError(f"the gallery's sweep failed (exit {code})")
        write_animation(sweep, Path(tmp) / "crowd.gif", AnimationOptions(fps=8, speed=2, size=(480, 360)))
        files["gallery/crowd.gif"] = (Path(tmp) / "crowd.gif").read_bytes()
    return page + sweep_page + ["![crowd animation](gallery/crowd.gif)\n"]


MUJOCO = """
from varipole import plots
from varipole.mujoco_plant import simulate_mujoco
from varipole.scenarios import builtin, from_dict

source = builtin("paper-dynamic-mujoco").source
scenario = from_dict({**source, "duration": 4.0, "metrics": {"settle_time": 2.0}})  # the first 4 s
result = simulate_mujoco(scenario, video="mujoco.gif", fps=10, size=(300, 400))  # (height, width) px
ideal = scenario.on_model().simulate()                  # the same law on the model it was derived from
figs = plots.run_figures(scenario, result, ideal=ideal)  # path, signals and comparison
"""


def _mujoco_example(keep, files: dict[str, bytes]) -> list[str]:  # noqa: ANN001
    page = ["## On a MuJoCo body\n"]
    try:
        import mujoco  # noqa: F401
    except ImportError:
        return page + ["MuJoCo is not installed where this site was built (`pip install \".[docs,mujoco]\"`); "
                       "the example is shown, not run:\n", _shown(MUJOCO)]  # fmt: skip
    import os

    from varipole import SimulationError

    cwd, animated = os.getcwd(), True
    with tempfile.TemporaryDirectory() as tmp:
        os.chdir(tmp)
        try:
            names = _run(MUJOCO)
            files["gallery/mujoco.gif"] = (Path(tmp) / "mujoco.gif").read_bytes()
        except SimulationError as exc:  # no OpenGL context here: the run and its figures, without the GIF
            if "OpenGL" not in str(exc):
                raise
            print(f"gallery: the MuJoCo animation is left out: {exc}", file=sys.stderr)
            names, animated = _run(MUJOCO.replace(', video="mujoco.gif", fps=10, size=(300, 400)', "")), False
        finally:
            os.chdir(cwd)
    page += ["The dynamic law driving a rigid body MuJoCo integrates (wheels with inertia, a caster, contacts "
             "with friction), against the same law on the ideal model; `varipole run paper-dynamic-mujoco --gif` "
             "writes the same files. Rendering is offscreen (`MUJOCO_GL=egl` headless):\n", _shown(MUJOCO)]
    figs = names["figs"]
    for name in keep({k: figs[k] for k in ("comparison", "path") if k in figs}, "mujoco-"):
        page.append(f"![{name}]({name})\n")
    page.append("![MuJoCo animation](gallery/mujoco.gif)\n" if animated else
                "(No OpenGL where this site was built: the animation is left out.)\n")
    return page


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


