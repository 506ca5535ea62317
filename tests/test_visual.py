"""Visual regression: figure.png and report.html of a fixed short kinematic run against stored references.

The images are compared by SSIM (structural similarity, Wang et al. 2004, 7x7 windows on grey levels) averaged per
tile of a grid: one tile that changes (a legend or a panel gone, a title moved) fails the test even when the rest of
the image is the same. report.html is rendered to PNG by headless Chromium where one is installed (the Debian
package ``chromium``; ``./scripts/setup`` installs it) and its tag structure (tags and classes, no text) is compared
in every case. The references live in ``tests/visual/``; after an intended change of the layout, rewrite them with

    TFSERVO_UPDATE_VISUAL=1 .venv/bin/python -m pytest tests/test_visual.py

and look at the new PNGs before committing them.
"""

from __future__ import annotations

import html.parser
import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import SCENARIOS
from PIL import Image

import tfservo
from tfservo.apps import figures
from tfservo.apps.report import build_report

VISUAL = Path(__file__).parent / "visual"
UPDATE = os.environ.get("TFSERVO_UPDATE_VISUAL") == "1"
#: The fixed run: Fig. 5 for 18 s (the first moving segment shaded, the pan panel, the ||g|| check not evaluated).
OVERRIDES = ["duration=18"]
#: Each tile's mean SSIM must reach this. Re-rendering the same run gives 1.0; a removed legend gives < 0.8 on its tile.
TILE_SSIM_MIN = 0.95
GRID = (8, 8)  #: tiles (rows, columns)
REPORT_WINDOW = (1400, 1150)  #: Chromium's window [px]: the table and the figure


def _grey(path: Path) -> np.ndarray:
    return np.asarray(Image.open(path).convert("L"), dtype=float) / 255.0


def _box(x: np.ndarray, w: int) -> np.ndarray:
    """Mean over every w x w window ('valid' positions), by summed-area table."""
    c = np.pad(x, ((1, 0), (1, 0))).cumsum(0).cumsum(1)
    return (c[w:, w:] - c[:-w, w:] - c[w:, :-w] + c[:-w, :-w]) / (w * w)


def ssim_map(a: np.ndarray, b: np.ndarray, w: int = 7) -> np.ndarray:
    """SSIM of two grey images in [0, 1] on every w x w window (C1 = (0.01)^2, C2 = (0.03)^2)."""
    c1, c2 = 0.01**2, 0.03**2
    ma, mb = _box(a, w), _box(b, w)
    va, vb = _box(a * a, w) - ma**2, _box(b * b, w) - mb**2
    cov = _box(a * b, w) - ma * mb
    return ((2 * ma * mb + c1) * (2 * cov + c2)) / ((ma**2 + mb**2 + c1) * (va + vb + c2))


def tile_ssim(a: np.ndarray, b: np.ndarray, grid: tuple[int, int] = GRID) -> np.ndarray:
    """Mean SSIM per tile of ``grid`` (rows, columns)."""
    s = ssim_map(a, b)
    rows = np.array_split(np.arange(s.shape[0]), grid[0])
    cols = np.array_split(np.arange(s.shape[1]), grid[1])
    return np.array([[s[np.ix_(r, c)].mean() for c in cols] for r in rows])


def compare_png(actual: Path, reference: Path) -> tuple[bool, str]:
    """(same, message): same size and every tile's SSIM >= TILE_SSIM_MIN."""
    a, b = _grey(actual), _grey(reference)
    if a.shape != b.shape:
        return False, f"{actual.name}: size {a.shape[::-1]} differs from the reference's {b.shape[::-1]}"
    t = tile_ssim(a, b)
    i, j = np.unravel_index(np.argmin(t), t.shape)
    msg = (
        f"{actual.name}: worst tile (row {i}, column {j}) SSIM {t[i, j]:.3f} (min {TILE_SSIM_MIN}), mean {t.mean():.3f}"
    )
    return bool(t.min() >= TILE_SSIM_MIN), msg


class _Skeleton(html.parser.HTMLParser):
    """The tag structure of a page: one line per start tag with its class, indented by depth; no text, no data."""

    VOID = {"meta", "img", "br", "link", "input", "hr"}

    def __init__(self) -> None:
        super().__init__()
        self.lines: list[str] = []
        self.depth = 0

    def handle_starttag(self, tag, attrs):
        cls = dict(attrs).get("class")
        self.lines.append("  " * self.depth + tag + (f".{cls}" if cls else ""))
        if tag not in self.VOID:
            self.depth += 1

    def handle_endtag(self, tag):
        if tag not in self.VOID:
            self.depth -= 1


def skeleton(text: str) -> str:
    """:class:`_Skeleton` of an HTML page, as text."""
    p = _Skeleton()
    p.feed(text)
    return "\n".join(p.lines) + "\n"


def chromium() -> str | None:
    """The headless browser: $TFSERVO_CHROMIUM, else chromium / chromium-browser / google-chrome on PATH."""
    env = os.environ.get("TFSERVO_CHROMIUM")
    if env:
        return env
    return next((p for p in map(shutil.which, ("chromium", "chromium-browser", "google-chrome")) if p), None)


def screenshot(page: Path, png: Path, browser: str, window: tuple[int, int] = REPORT_WINDOW) -> Path:
    """Render ``page`` to ``png`` with headless Chromium (fixed window and scale; no GPU, no sandbox)."""
    cmd = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--force-device-scale-factor=1"]
    cmd += [f"--window-size={window[0]},{window[1]}", f"--screenshot={png}", page.resolve().as_uri()]
    subprocess.run(cmd, check=True, capture_output=True, timeout=60)
    return png


def _check(actual: Path, name: str) -> None:
    ref = VISUAL / name
    if UPDATE:
        VISUAL.mkdir(exist_ok=True)
        shutil.copyfile(actual, ref)
        return
    assert ref.is_file(), f"no reference {ref}: run TFSERVO_UPDATE_VISUAL=1 pytest {Path(__file__).name}"
    same, msg = compare_png(actual, ref)
    assert same, msg + f" (actual image: {actual}; if intended, update the references: see {Path(__file__).name})"


@pytest.fixture(scope="module")
def fixed_run(tmp_path_factory):
    """The fixed run's directory and report (start time, version and wall time fixed so the page is too)."""
    root = tmp_path_factory.mktemp("visual")
    scn = tfservo.load_scenario(SCENARIOS / "fig5_pan_moving_target.yaml", OVERRIDES)
    res = tfservo.run_scenario(scn, root / "fig5_short", record=False, progress=False, log=lambda s: None)
    info = json.loads((root / "fig5_short" / "run.json").read_text())
    info |= {"started_at": "2026-01-01T00:00:00Z", "tfservo_version": "0.0.0", "source": "fig5_pan_moving_target.yaml"}
    (root / "fig5_short" / "run.json").write_text(json.dumps(info))
    m = json.loads((root / "fig5_short" / "metrics.json").read_text()) | {"wall_s": 1.0, "real_time_factor": 18.0}
    (root / "fig5_short" / "metrics.json").write_text(json.dumps(m))
    report = build_report([root / "fig5_short"], root / "report.html")
    return root, res, report


def test_figure_png_matches_the_reference(fixed_run):
    root, _, _ = fixed_run
    _check(root / "fig5_short" / "figure.png", "figure.png")


def test_the_comparison_sees_a_missing_legend_or_panel(fixed_run, tmp_path):
    """The measure itself: the same figure without its norm legend, or without the pan panel, fails."""
    if UPDATE:
        pytest.skip("updating the references")
    _, res, _ = fixed_run
    kw = figures.figure_kwargs(res.scenario, res.metrics)
    fig = figures.render_run(res.trajectory, **kw)
    fig.axes[0].get_legend().remove()
    fig.savefig(tmp_path / "no_legend.png", dpi=120)
    same, msg = compare_png(tmp_path / "no_legend.png", VISUAL / "figure.png")
    assert not same, msg
    figures.plot_run(res.trajectory, tmp_path / "no_pan.png", **(kw | {"pan": False}))
    assert not compare_png(tmp_path / "no_pan.png", VISUAL / "figure.png")[0]


def test_report_html_structure_matches_the_reference(fixed_run):
    _, _, report = fixed_run
    text = skeleton(report.read_text())
    ref = VISUAL / "report.structure.txt"
    if UPDATE:
        ref.write_text(text)
        return
    assert text == ref.read_text(), "report.html's tag structure changed (update the references if intended)"
    broken = report.read_text().replace('<p class="summary">', '<p class="x">', 1)
    assert skeleton(broken) != ref.read_text()  # the measure sees a changed block


@pytest.mark.skipif(chromium() is None, reason="no headless Chromium (apt-get install chromium; ./scripts/setup)")
def test_report_png_matches_the_reference(fixed_run, tmp_path):
    root, _, report = fixed_run
    browser = chromium()
    assert browser is not None
    png = screenshot(report, root / "report.png", browser)
    _check(png, "report.png")
    if not UPDATE:  # the measure on the page: the summary line (under the title) painted over must show
        page = np.asarray(Image.open(png).convert("RGB")).copy()
        page[40:70, :700] = 255
        Image.fromarray(page).save(tmp_path / "blanked.png")
        same, msg = compare_png(tmp_path / "blanked.png", VISUAL / "report.png")
        assert not same, msg
