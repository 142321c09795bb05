"""The overcut report: JSON ↔ HTML consistency, offline HTML with embedded images, pictures,
and a render in headless Chromium (screenshot non-blank, every image decoded)."""

import base64
import io
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from oracles import gap_to_surface

from flankcam import plan as planning
from flankcam.report import figures, render_html
from flankcam.toolpath import DeviationMap

ROOT = Path(__file__).resolve().parents[1]
REQUIRED = os.environ.get("CI") not in (None, "", "0", "false")
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                  "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync"]


@pytest.fixture(scope="module")
def wall(tmp_path_factory):
    """The twisted-wall sample planned and written (strategy table skipped: speed)."""
    folder = tmp_path_factory.mktemp("report")
    src = folder / "twisted_wall.xyz"
    shutil.copy(ROOT / "samples" / "twisted_wall.xyz", src)
    result = planning.plan(src, tool_radius=6.0, compare=False)
    paths = planning.output_paths(src, planning.DEFAULT_POST)
    planning.write_plan(result, paths, date="2026-01-02")
    return folder, result, paths


def png_pixels(data):
    from matplotlib.image import imread

    return imread(io.BytesIO(data), format="png")


def test_json_headline_is_the_gap_to_the_true_wall(wall):
    """The headline overcut / undercut (mm, positive) against an oracle written in this test:
    the sample's exact wall (make_samples.twisted_wall) against the cutter at the program's
    block ends read by the parser, interpolated 20 steps per block with the axis normalised
    — it differs from the report by the rebuilt surface's fit (σ 0.02 mm scan) only."""
    sys.path.insert(0, str(ROOT / "samples"))
    from make_samples import twisted_wall

    from flankcam.model import Cutter
    from flankcam.post import parse_program

    _, _, paths = wall
    r = json.loads(paths["report_json"].read_text())
    assert r["units"] == "mm"
    tool = r["tool"]
    cutter = Cutter(tool["radius_mm"], tool["flute_length_mm"], tool["gauge_length_mm"])
    tp = parse_program(paths["program"].read_text(), r["post"]["name"], cutter=cutter).toolpath
    over, under = gap_to_surface(twisted_wall, tp, cutter)
    assert under > 0.05  # the optimized path stands off by the measurement band
    assert r["max_undercut_mm"] == pytest.approx(under, abs=0.01)
    assert r["max_overcut_mm"] == pytest.approx(over, abs=0.01)
    assert r["max_overcut_mm"] <= r["overcut_tol_mm"] and r["exit_code"] == 0


def test_html_is_offline_and_embeds_three_pictures(wall):
    _, _, paths = wall
    html = paths["report_html"].read_text()
    assert "2026-01-02" in html
    assert not re.search(r"(src|href)=[\"']?(https?:)?//", html)  # no CDN, no network
    imgs = re.findall(r'<img id="(\w+)"[^>]*src="data:image/png;base64,([^"]+)"', html)
    assert [k for k, _ in imgs] == ["deviation", "along_u", "view3d"]
    for _, b64 in imgs:
        assert base64.b64decode(b64).startswith(b"\x89PNG")
    # the deviation PNG file is the picture in the page
    assert base64.b64decode(imgs[0][1]) == paths["deviation_png"].read_bytes()


def test_every_headline_number_of_the_html_is_in_the_json(wall):
    _, _, paths = wall
    r = json.loads(paths["report_json"].read_text())
    html = paths["report_html"].read_text()
    for value in (r["max_overcut_mm"], r["max_undercut_mm"], r["mean_undercut_mm"]):
        # deviations to 0.1 µm; below that in scientific notation
        text = f"{value:.3e}" if 0 < abs(value) < 1e-4 else f"{value:.4f}"
        assert f"{text} mm" in html
    assert f"{r['machining']['program']['feed_time_min']:.3f} min" in html
    for rule in r["recognition"]["rules"]:
        assert f"{rule['length_mm']:.4f}" in html
        assert f"{rule['twist_deg']:.4f}" in html
    for rail in r["recognition"]["rails"]:
        for p in rail["control_points"]:
            assert f"{p[0]:.4f}" in html
    for row in r["machining"]["intervals"]["rules"]:
        assert f"{row['prediction_half_width_mm']:.4f}" in html
    for name, rng in r["machining"]["program"]["rotary_ranges"].items():
        assert f"{name} {rng['min_deg']:.3f}°" in html
    # every parameter is listed
    for key in r["parameters"]:
        assert f">{key}<" in html


def test_html_of_an_out_of_tolerance_report_says_so(wall):
    _, result, _ = wall
    rep = json.loads(json.dumps(result.report))
    rep["within_tolerance"] = False
    rep["verdict"] = "planned, OUT OF TOLERANCE (overcut beyond the tolerance)"
    rep["notes"] = ["OUT OF TOLERANCE: overcut 0.0200 mm > 0.01 mm, deepest at u=0.250"]
    html = render_html(rep, {}, date="2026-01-02")
    assert "class='verdict bad'" in html and "u=0.250" in html


def test_deviation_picture_uses_diverging_colours():
    u, v = np.linspace(0, 1, 41), np.linspace(0, 1, 11)
    d = np.outer(np.linspace(-0.02, 0.02, 41), np.ones(11))  # overcut at u=0, undercut at u=1
    dev = DeviationMap(u, v, d, np.zeros((41, 11, 3)))
    img = png_pixels(figures.deviation_png(dev, 0.01))
    h, w = img.shape[:2]
    row = img[h // 2]
    reds = np.flatnonzero((row[:, 0] > 0.6) & (row[:, 2] < 0.4))
    blues = np.flatnonzero((row[:, 2] > 0.6) & (row[:, 0] < 0.4))
    assert reds.size > 20 and blues.size > 20
    assert reds.mean() < blues.mean()  # red (overcut) where the deviation is negative
    # byte-identical on a second render (no date, no version in the PNG)
    assert figures.deviation_png(dev, 0.01) == figures.deviation_png(dev, 0.01)


def chromium():
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        if REQUIRED:
            pytest.fail("chromium is required here (CI): sh .ci/setup-chromium.sh")
        pytest.skip("chromium not installed (sh .ci/setup-chromium.sh)")
    return exe


def run_chromium(exe, *args):
    with tempfile.TemporaryDirectory() as profile:
        proc = subprocess.run([exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", *args],
                              capture_output=True, text=True, timeout=90,
                              stdin=subprocess.DEVNULL)
    return proc


def test_report_renders_in_headless_chromium(wall, tmp_path):
    exe = chromium()
    _, _, paths = wall
    url = paths["report_html"].resolve().as_uri()
    shot = tmp_path / "shot.png"
    proc = run_chromium(exe, f"--screenshot={shot}", "--window-size=1280,2000", url)
    assert proc.returncode == 0, proc.stderr[-2000:]
    img = png_pixels(shot.read_bytes())
    assert img.shape[0] == 2000 and img.shape[1] == 1280
    rgb = img[..., :3]
    # non-blank: text, tables and the heat map give many distinct colours and dark pixels
    assert rgb.std() > 0.05
    assert np.mean(rgb.sum(axis=2) < 1.0) > 0.005
    colours = np.unique((rgb * 255).astype(np.uint8).reshape(-1, 3), axis=0)
    assert len(colours) > 200
    # the page's own script counts the images that decoded (naturalWidth > 0)
    proc = run_chromium(exe, "--dump-dom", "--virtual-time-budget=5000", url)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert 'data-images-loaded="3/3"' in proc.stdout


def test_html_of_an_undercut_out_of_tolerance_report_names_the_side(wall):
    """The same wall planned with a 0.05 mm undercut bound (it leaves ~0.086 mm): exit 4, and
    the verdict, the headline table and the notes name the undercut and its point."""
    folder, _, _ = wall
    result = planning.plan(folder / "twisted_wall.xyz", tool_radius=6.0, compare=False,
                           undercut_tol=0.05)
    assert result.exit_code == planning.EXIT_OUT_OF_TOLERANCE
    rep = json.loads(json.dumps(result.report))
    d = rep["deviation"]
    assert d["overcut_within_tolerance"] and not d["undercut_within_tolerance"]
    assert rep["within_tolerance"] is False and rep["undercut_tol_mm"] == 0.05
    html = render_html(rep, {}, date="2026-01-02")
    assert "class='verdict bad'" in html
    assert "planned, OUT OF TOLERANCE (undercut beyond the tolerance)" in html
    row = re.search(r"<tr><td class=l>max undercut \(material left\)</td>(.*?)</tr>", html)
    assert row and "0.0500 mm" in row.group(1) and "NO" in row.group(1)
    t = d["thickest_undercut"]
    assert f"u={t['u']:.4f}, v={t['v']:.4f}" in html
    assert f"u={t['u']:.3f}, v={t['v']:.3f}" in html  # the note
    both = dict(d, overcut_within_tolerance=False)
    assert planning.Verdict(both, 4, ()).text.endswith(
        "(overcut and undercut beyond the tolerance)")


def test_pictures_mark_the_undercut_tolerance_when_it_matters():
    u, v = np.linspace(0, 1, 41), np.linspace(0, 1, 11)
    big = DeviationMap(u, v, np.outer(np.linspace(0.0, 0.03, 41), np.ones(11)),
                       np.zeros((41, 11, 3)))
    small = DeviationMap(u, v, big.deviation * 0.01, big.points)
    # undercut reaching the bound: a dotted line (and contour) that changes the picture
    assert figures.along_u_png(big, 0.01, undercut_tol=0.02) != figures.along_u_png(big, 0.01)
    assert (figures.deviation_png(big, 0.01, undercut_tol=0.02)
            != figures.deviation_png(big, 0.01))
    # far below it: left out (it would only squash the scale)
    assert figures.along_u_png(small, 0.01, undercut_tol=0.1) == figures.along_u_png(small, 0.01)
