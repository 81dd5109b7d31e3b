"""``varipole animate`` and ``varipole report`` on a finished run's folder (and ``animate`` on a sweep's).

Oracles: Pillow's GIF decoder and ffmpeg's own frame count (through
imageio-ffmpeg) for the files; the frame count and frame duration from the
options by arithmetic; the robot's outline against its geometry (wheel
centres ``2b`` apart, the heading arrow's tip ahead along ``theta``); a
real headless Chromium for the report (no console error, every image
decodes, a screenshot that is not blank).
"""

from __future__ import annotations

import json
import math
import re
import shutil

import numpy as np
import pytest

pytest.importorskip("matplotlib")
from PIL import Image  # noqa: E402

from varipole.cli import main  # noqa: E402
from varipole.pictures import animate, report  # noqa: E402

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
BROWSER_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                "--disable-component-update", "--no-first-run"]  # fmt: skip


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "kinematic"
    assert main(["run", "paper-kinematic", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def gif(run_dir):
    out = run_dir.with_name("anim")
    assert main(["animate", str(run_dir), "--out", str(out), "--fps", "5", "--size", "320x240"]) == 0
    return out / "animation.gif"


def test_frame_times_cover_the_run_at_the_frame_rate():
    assert len(animate.frame_times(20.0, 20.0, 1.0)) == 401
    t = animate.frame_times(20.0, 20.0, 2.0)
    assert len(t) == 201 and t[-1] == pytest.approx(20.0)
    t = animate.frame_times(1.0, 3.0, 1.0)  # 1/3 s steps: 0, 1/3, 2/3, 1
    assert np.allclose(t, [0, 1 / 3, 2 / 3, 1])


def test_the_robot_outline_matches_its_geometry():
    b, r, theta = 0.2, 0.05, 0.7
    chassis, right, left, arrow = animate._body(1.0, 2.0, theta, b, r)
    centre_r, centre_l = right.mean(axis=0), left.mean(axis=0)
    assert math.dist(centre_r, centre_l) == pytest.approx(2 * b)
    assert np.allclose((centre_r + centre_l) / 2, (1.0, 2.0))
    assert math.dist(right[0], right[1]) == pytest.approx(2 * r)  # the wheel is its diameter long
    tip = arrow[1] - (1.0, 2.0)
    assert math.atan2(tip[1], tip[0]) == pytest.approx(theta)


def test_animate_writes_a_gif_of_the_whole_run(gif):
    with Image.open(gif) as img:
        assert img.format == "GIF" and img.size == (320, 240)
        assert img.n_frames == len(animate.frame_times(20.0, 5.0, 1.0))
        assert img.info["duration"] == 200
        first = np.asarray(img.convert("RGB"))
        img.seek(img.n_frames - 1)
        last = np.asarray(img.convert("RGB"))
    assert (first.astype(int).sum(axis=-1) < 600).mean() > 0.01, "the first frame is blank"
    assert np.abs(first.astype(int) - last).sum() > 1000, "nothing moved"


def test_animate_mp4_has_every_frame(run_dir, tmp_path):
    ffmpeg = pytest.importorskip("imageio_ffmpeg")
    out = tmp_path / "mp4"
    assert main(["animate", str(run_dir), "--out", str(out), "--format", "mp4", "--fps", "10", "--speed", "4",
                 "--size", "320x240"]) == 0  # fmt: skip
    mp4 = out / "animation.mp4"
    assert mp4.read_bytes()[4:8] == b"ftyp"
    frames, _ = ffmpeg.count_frames_and_secs(str(mp4))
    assert frames == len(animate.frame_times(20.0, 10.0, 4.0))


@pytest.mark.parametrize("extra, option", [(["--size", "321x240"], "--size"), (["--fps", "0"], "--fps"),
                                           (["--speed", "-1"], "--speed"), (["--size", "big"], "--size")])  # fmt: skip
def test_animate_refuses_a_bad_option_in_one_line(run_dir, tmp_path, capsys, extra, option):
    assert main(["animate", str(run_dir), "--out", str(tmp_path / "a"), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("varipole: error: ") and option in err[0]
    assert not (tmp_path / "a").exists()


def test_animate_and_report_refuse_a_folder_that_is_no_run(tmp_path, capsys):
    for command in ("animate", "report"):
        assert main([command, str(tmp_path), "--out", str(tmp_path / "x")]) == 2
        assert "varipole: error: `DIR`" in capsys.readouterr().err


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory):
    """A sweep of four robots started across the path at -1.6, -0.8, 0.8 and 1.6 m, its trajectories kept."""
    pytest.importorskip("pyarrow")
    root = tmp_path_factory.mktemp("sweep")
    (root / "s.toml").write_text('base = "paper-kinematic"\nruns = 1\nseed = 3\n'
                                 '[axes."initial.across"]\nvalues = [-1.6, -0.8, 0.8, 1.6]\n', encoding="utf-8")
    out = root / "sweep"
    assert main(["sweep", str(root / "s.toml"), "--out", str(out), "--save-trajectories", "50", "--no-plots"]) == 0
    return out


def test_animate_draws_every_robot_of_a_sweep(sweep_dir):
    out = sweep_dir.with_name("anim")
    assert main(["animate", str(sweep_dir), "--out", str(out), "--fps", "2", "--speed", "10", "--size", "480x360"]) == 0
    robots = animate.read_robots(sweep_dir)
    assert robots.count == 4 and robots.what == "sweep"
    with Image.open(out / "animation.gif") as img:
        assert img.n_frames == len(animate.frame_times(20.0, 2.0, 10.0))
        first = np.asarray(img.convert("RGB")).astype(int)
    # where each robot starts, in pixels, by the axes' own transform (matplotlib's, not the drawing code's)
    frames = animate.Frames(robots, (480, 360))
    x0, y0 = robots.x[:, 0], robots.y[:, 0]
    across = np.hypot(x0 - robots.x_d[:, 0], y0 - robots.y_d[:, 0])
    assert np.allclose(np.sort(across), [0.8, 0.8, 1.6, 1.6])  # the saved trajectories start where the sweep put them

    def pixel(x, y):
        px, py = frames.ax.transData.transform((x, y))
        return first[int(round(360 - py)), int(round(px))]

    blue = [pixel(x, y) for x, y in zip(x0, y0)]  # the chassis, the robot's colour at low alpha over white
    assert all(p[2] - p[0] > 20 for p in blue), blue
    spread = np.stack([x0 - x0.mean(), y0 - y0.mean()], axis=1)
    order = np.argsort(spread @ np.linalg.svd(spread)[2][0])  # along the line they start on
    gaps = [pixel((x0[a] + x0[b]) / 2, (y0[a] + y0[b]) / 2) for a, b in zip(order[:-1], order[1:])]
    assert sum(int(p[2] - p[0] > 20) for p in gaps) <= 1, "the robots run into one blob"  # the middle gap: the path


def test_a_crowd_draws_every_robot():
    # more robots than animate.CROWD, standing on a 12 x 12 grid 1 m apart, each 0.1 m half-track
    n = 144
    assert n > animate.CROWD
    gx, gy = np.meshgrid(np.arange(12.0), np.arange(12.0))
    x = np.repeat(gx.reshape(-1, 1), 3, axis=1)
    y = np.repeat(gy.reshape(-1, 1), 3, axis=1)
    robots = animate.Robots(t=np.array([0.0, 1.0, 2.0]), x=x, y=y, theta=np.zeros((n, 3)), x_d=x + 0.3, y_d=y,
                            half_track=np.full(n, 0.1), wheel_radius=np.full(n, 0.03), what="sweep")
    frames = animate.Frames(robots, (640, 640))
    img = np.asarray(frames.frame(1.0)).astype(int)
    inset = frames.inset_box

    def pixel(px, py):
        return img[int(round(640 - py)), int(round(px))]

    seen = 0
    for (px, py) in frames.ax.transData.transform(np.stack([x[:, 0], y[:, 0]], axis=1)):
        if inset[0] - 3 <= px <= inset[2] + 3 and inset[1] - 3 <= 640 - py <= inset[3] + 3:
            continue  # under the inset, which stays on top
        p = pixel(px, py)
        seen += 1
        assert p[2] - p[0] > 40, (px, py, p)  # the body's colour at its centre
    assert seen > 100
    # halfway between two neighbours (0.5 m apart from each, bodies 0.11 m long): the background
    px, py = frames.ax.transData.transform((0.5, 0.5))
    p = pixel(px, py)
    assert abs(p[2] - p[0]) < 20, p


def test_animate_refuses_a_sweep_without_trajectories(sweep_dir, tmp_path, capsys):
    bare = tmp_path / "bare"
    shutil.copytree(sweep_dir, bare)
    pq = pytest.importorskip("pyarrow.parquet")
    table = pq.read_table(bare / "results.parquet")
    pq.write_table(table.drop_columns(["trajectory"]), bare / "results.parquet")
    assert main(["animate", str(bare), "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--save-trajectories" in err[0]


@pytest.fixture(scope="module")
def page(run_dir, gif):
    shutil.copytree(gif.parent, run_dir.with_name(run_dir.name + "-animation"))  # where report looks for it
    out = run_dir.with_name("report")
    assert main(["report", str(run_dir), "--out", str(out)]) == 0
    return out / "report.html"


def test_the_report_is_self_contained(page):
    text = page.read_text(encoding="utf-8")
    sources = re.findall(r'\b(?:src|href)="([^"]*)"', text)
    assert sources and all(s.startswith("data:") for s in sources)
    assert "<script" not in text and "http://" not in text.split("</head>")[0]
    for needle in ("figures/path.svg", "figures/signals.svg", "Animation", "paper-kinematic", "stable"):
        assert needle in text


def test_the_report_shows_the_metrics_of_the_summary(run_dir, page):
    summary = json.loads((run_dir / "summary.json").read_text())
    text = page.read_text(encoding="utf-8")
    assert format(summary["metrics"]["max_error"], ".3e") in text
    assert summary["stability"]["x"]["verdict"].split(":")[0] in text


def test_markdown_tables_become_html_tables():
    html = report.markdown_html("# Title\n\n| a | b |\n|---|--:|\n| 1 | `x` |\n\ntext **bold**\n")
    assert "<h2>Title</h2>" in html
    assert "<th>a</th><th>b</th>" in html and "<td>1</td><td><code>x</code></td>" in html
    assert "---" not in html and "<b>bold</b>" in html


def test_a_compare_folder_is_reported_with_its_tables(tmp_path):
    folder = tmp_path / "compare"
    (folder / "figures").mkdir(parents=True)
    (folder / "compare.json").write_text(json.dumps({"versions": {"varipole": "0"}}))
    (folder / "compare.md").write_text("| controller | settle |\n|---|---|\n| kanayama | 3.1 |\n")
    Image.new("RGB", (40, 30), "white").save(folder / "figures" / "tradeoff.png")
    assert report.kind(folder) == "compare"
    text = report.report_html(folder)
    assert "<td>kanayama</td>" in text and "data:image/png;base64," in text


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium on PATH (apt-get install chromium; .ci/run installs it)")
def test_the_report_opens_in_headless_chromium(page, tmp_path):
    sync_api = pytest.importorskip("playwright.sync_api", reason="the playwright package is not installed")
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=BROWSER_ARGS)
        try:
            tab = browser.new_page(viewport={"width": 1100, "height": 900})
            errors = []
            tab.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            tab.on("pageerror", lambda e: errors.append(str(e)))
            tab.goto(page.as_uri(), wait_until="load")
            images = tab.evaluate("Array.from(document.images).map(i => [i.alt, i.complete, i.naturalWidth])")
            shot = tab.screenshot(full_page=False)
        finally:
            browser.close()
    assert errors == []
    assert len(images) >= 3 and all(done and width > 0 for _, done, width in images), images
    pixels = np.asarray(Image.open(__import__("io").BytesIO(shot)).convert("L"))
    assert pixels.std() > 10 and (pixels < 128).mean() > 0.005, "the screenshot is blank"
