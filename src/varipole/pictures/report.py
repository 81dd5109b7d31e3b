"""``varipole report``: one self-contained HTML page of a finished run, a ``compare`` folder or a sweep folder.

The page needs no network and no other file: the styles are inline, every
figure and the animation are embedded as ``data:`` URIs (SVG figures stay
vector), and there is no script. A run's page holds the scenario as read,
the metrics, the stability verdict with its numbers, the figures, the
animation if there is one (the run's ``figures/run.gif`` or a
``varipole animate`` folder beside it) and the versions; a ``compare``
folder's page holds its tables (``compare.md``) and figures; a sweep
folder's its summary and figures.
"""

from __future__ import annotations

import base64
import html
import json
import os
import re
from pathlib import Path
from typing import Any

from .. import __version__
from .._errors import ScenarioError

__all__ = ["kind", "report_html", "markdown_html"]

#: MIME types of what a page embeds.
_MIME = {".svg": "image/svg+xml", ".png": "image/png", ".gif": "image/gif", ".mp4": "video/mp4"}

_CSS = """
body{font-family:"DejaVu Serif",Georgia,serif;max-width:62rem;margin:2rem auto;padding:0 1rem;color:#222;
line-height:1.45}
h1{font-size:1.6rem;margin-bottom:.2rem}h2{font-size:1.2rem;border-bottom:1px solid #ccc;margin-top:2rem}
table{border-collapse:collapse;margin:.6rem 0;font-size:.9rem;display:block;overflow-x:auto;max-width:100%}td,th{border:1px solid #ccc;padding:.2rem .5rem;
text-align:left;vertical-align:top}th{background:#f3f3f3}td.n{text-align:right;font-family:monospace}
pre{background:#f7f7f7;padding:.6rem;overflow:auto;font-size:.85rem}figure{margin:1rem 0}
figure img,figure video{max-width:100%;height:auto;border:1px solid #eee}figcaption{font-size:.85rem;color:#555}
.ok{color:#227722;font-weight:bold}.bad{color:#bb2222;font-weight:bold}.muted{color:#666;font-size:.85rem}
"""


def kind(folder: Path) -> str:
    """``"run"``, ``"compare"`` or ``"sweep"``: what wrote ``folder``; :class:`ScenarioError` if none did."""
    folder = Path(folder)
    if (folder / "compare.json").is_file():
        return "compare"
    if (folder / "results.csv").is_file() or (folder / "results.parquet").is_file():
        return "sweep"
    if (folder / "summary.json").is_file() and (folder / "trajectory.csv").is_file():
        return "run"
    raise ScenarioError("DIR", f"must be a folder `varipole run`, `compare` or `sweep` wrote; {os.fspath(folder)!r} "
                        "has no summary.json with trajectory.csv, compare.json or results.csv.")  # fmt: skip


def _uri(path: Path) -> str:
    return f"data:{_MIME[path.suffix]};base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _e(value: Any) -> str:
    return html.escape(str(value))


def _figures(folder: Path) -> str:
    """Every figure of ``folder/figures`` (SVG where there is one, else PNG), embedded."""
    figs = Path(folder) / "figures"
    if not figs.is_dir():
        return "<p class=muted>No figures (the run was made with <code>--no-plots</code>).</p>"
    stems = sorted({p.stem for p in figs.iterdir() if p.suffix in (".svg", ".png")})
    out = []
    for stem in stems:
        path = figs / f"{stem}.svg" if (figs / f"{stem}.svg").is_file() else figs / f"{stem}.png"
        out.append(f'<figure><img src="{_uri(path)}" alt="{_e(stem)}"><figcaption>figures/{_e(path.name)}'
                   "</figcaption></figure>")  # fmt: skip
    return "\n".join(out)


def _animation(folder: Path) -> str:
    """The run's animation, if there is one: ``figures/run.gif`` or a ``DIR-animation`` folder beside it."""
    folder = Path(folder).resolve()
    beside = folder.with_name(folder.name + "-animation")
    for path in (folder / "figures" / "run.gif", beside / "animation.gif", beside / "animation.mp4"):
        if path.is_file():
            where = path.relative_to(folder.parent)
            if path.suffix == ".mp4":
                media = f'<video controls loop muted src="{_uri(path)}"></video>'
            else:
                media = f'<img src="{_uri(path)}" alt="animation">'
            return f"<h2>Animation</h2><figure>{media}<figcaption>{_e(where)}</figcaption></figure>"
    return ""


def _rows(rows: list[tuple[str, Any]]) -> str:
    return "<table>" + "".join(f"<tr><th>{_e(k)}</th><td class=n>{_e(v)}</td></tr>" for k, v in rows) + "</table>"


def _num(x: Any, spec: str = ".3e") -> str:
    return "n/a" if x is None else format(float(x), spec) if isinstance(x, (int, float)) else str(x)


def _run_body(folder: Path, summary: dict[str, Any]) -> str:
    m = summary.get("metrics", {})
    rows = [
        ("max |e| (m)", _num(m.get("max_error"))),
        ("rms |e| (m)", _num(m.get("rms_error"))),
        (f"max |e| for t ≥ {_num(m.get('settle_time'), 'g')} s (m)", _num(m.get("max_error_after_settle"))),
        (f"rms |e| for t ≥ {_num(m.get('settle_time'), 'g')} s (m)", _num(m.get("rms_error_after_settle"))),
        ("final (e1, e2) (m)", ", ".join(_num(v) for v in (m.get("final_error") or {}).values())),
        *[(f"peak |{k}|", _num(v, ".4g")) for k, v in (m.get("peaks") or {}).items()],
    ]
    if "saturated_fraction" in m:
        rows.append(("saturated control samples (%)", _num(100 * (m["saturated_fraction"] or 0.0), ".2f")))
    stability = []
    for axis, r in (summary.get("stability") or {}).items():
        verdict = '<span class=ok>stable</span>' if r.get("stable") else '<span class=bad>NOT shown stable</span>'
        numbers = _rows([
            ("horizon (s)", " – ".join(_num(v, "g") for v in r.get("horizon_s", []))),
            ("(i) growth exponents", ", ".join(_num(v, ".4g") for v in r.get("growth_exponent", []))),
            ("(ii) mean Re ρ over the horizon", ", ".join(_num(v, ".4g") for v in r.get("extended_mean", []))),
            (f"(ii) worst {_num(r.get('window_s'), 'g')} s window mean", ", ".join(
                _num(v, ".4g") for v in r.get("worst_window_mean", []))),
            ("min |ρk − ρl|", _num(r.get("min_separation"), ".4g")),
        ])  # fmt: skip
        stability.append(f"<h3>axis {_e(axis)}: {verdict}</h3><p>{_e(r.get('verdict', ''))}</p>{numbers}")
    run = summary.get("run", {})
    run_rows = [(k, v) for k, v in run.items() if v is not None]
    scenario = json.dumps(summary.get("parameters", {}).get("scenario_table", {}), indent=2, ensure_ascii=False)
    return (
        f"<p>{_e(summary.get('description', ''))}</p>"
        f"<h2>Metrics</h2>{_rows(rows)}"
        f"<h2>Stability of the PD-eigenvalues</h2>{''.join(stability)}"
        f"<h2>Figures</h2>{_figures(folder)}"
        f"{_animation(folder)}"
        f"<h2>Scenario as read</h2><pre>{_e(scenario)}</pre>"
        f"<h2>Run</h2>{_rows(run_rows)}"
    )


def markdown_html(text: str) -> str:
    """The Markdown varipole writes (headings, pipe tables, paragraphs, ``code``) as HTML; anything else as text."""
    out: list[str] = []
    table: list[list[str]] = []

    def inline(s: str) -> str:
        s = _e(s)
        s = re.sub(r"`([^`]+)`", r"<code>\1</code>", s)
        return re.sub(r"\*\*([^*]+)\*\*", r"<b>\1</b>", s)

    def flush() -> None:
        if table:
            head, *body = table
            body = [r for r in body if not all(re.fullmatch(r":?-+:?", c.strip()) for c in r)]
            out.append("<table><tr>" + "".join(f"<th>{inline(c)}</th>" for c in head) + "</tr>" + "".join(
                "<tr>" + "".join(f"<td>{inline(c)}</td>" for c in r) + "</tr>" for r in body) + "</table>")  # fmt: skip
            table.clear()

    for line in text.splitlines():
        s = line.strip()
        if s.startswith("|"):
            table.append([c.strip() for c in s.strip("|").split("|")])
            continue
        flush()
        if s.startswith("#"):
            level = min(len(s) - len(s.lstrip("#")) + 1, 4)
            out.append(f"<h{level}>{inline(s.lstrip('#').strip())}</h{level}>")
        elif s:
            out.append(f"<p>{inline(s)}</p>")
    flush()
    return "\n".join(out)


def _versions(summary: dict[str, Any]) -> str:
    rows = [(f"{k} (run)", v) for k, v in (summary.get("versions") or {}).items()]
    rows.append(("varipole (report)", __version__))
    return f"<h2>Versions</h2>{_rows(rows)}"


def report_html(folder: str | os.PathLike[str]) -> str:
    """The page of ``folder`` (a run, ``compare`` or sweep folder), as one HTML document.

    Raises
    ------
    ScenarioError
        ``folder`` is none of those, or its files cannot be read.
    """
    folder = Path(folder)
    what = kind(folder)
    try:
        if what == "run":
            summary = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
            title = f"varipole run: {summary.get('scenario', folder.name)}"
            body = _run_body(folder, summary) + _versions(summary)
        elif what == "compare":
            settings = json.loads((folder / "compare.json").read_text(encoding="utf-8"))
            title = "varipole compare"
            md = folder / "compare.md"
            tables = markdown_html(md.read_text(encoding="utf-8")) if md.is_file() else ""
            body = f"{tables}<h2>Figures</h2>{_figures(folder)}" + _versions(settings)
        else:
            summary_path = folder / "summary.json"
            summary = json.loads(summary_path.read_text(encoding="utf-8")) if summary_path.is_file() else {}
            title = f"varipole sweep: {folder.name}"
            shown = json.dumps(summary, indent=2, ensure_ascii=False)
            body = f"<h2>Summary</h2><pre>{_e(shown)}</pre><h2>Figures</h2>{_figures(folder)}" + _versions(summary)
    except (OSError, ValueError) as exc:
        raise ScenarioError("DIR", f"{os.fspath(folder)!r}: {getattr(exc, 'strerror', None) or exc}.") from None
    return (
        "<!DOCTYPE html>\n<html lang=en><head><meta charset=utf-8>"
        '<meta name=viewport content="width=device-width, initial-scale=1">'
        f"<title>{_e(title)}</title><style>{_CSS}</style></head>\n<body><h1>{_e(title)}</h1>"
        f"<p class=muted>{_e(os.fspath(folder.resolve()))}</p>\n{body}\n</body></html>\n"
    )
