"""What a person sees: a recording rendered in the real native rerun viewer, headless (Xvfb with
``-extension Composite``, Vulkan on Mesa's software driver, ``import -window root``; the recipe is
hil.rerun.screenshot), and the screenshot checked: not blank, and in every view of the Overview
the colours of each of its series.

The recording is the README's validation run: ``hil validate`` of the synthetic NEDC dyno sample
(even split, no regeneration), so the Overview holds simulated and measured (dyno) series, EM1
and EM2 on top of each other (an even split), gaps (alpha and efficiencies) and the mode lane.

Skipped only where the viewer cannot start (no Xvfb, ImageMagick or Mesa's Vulkan driver: the
Debian packages in ``hil.rerun.screenshot.DEBIAN_PACKAGES``, which ``.ci/run`` installs); with
``CI`` or ``HIL_REQUIRE_VIEWER=1`` in the environment it fails instead.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hil.rerun import log as rl
from hil.rerun import screenshot as shot

ROOT = Path(__file__).resolve().parents[1]
SIZE_PX = (1600, 1000)
DYNO = ROOT / "hil" / "data" / "samples" / "dyno_nedc_synthetic.csv"
#: egui's layout at 1 px per point: the top bar and the tab bar above the Overview's grid, the
#: collapsed time panel below it; in each view its title bar above the plot, the x axis below.
GRID_TOP_PX, GRID_BOTTOM_MARGIN_PX = 61, 30
TITLE_PX, X_AXIS_PX, SIDE_PX = 34, 18, 4
#: A legend box (kept out of the check: its dots have the series' colours): width, and height
#: per series plus its margins.
LEGEND_W_PX, LEGEND_ROW_PX, LEGEND_PAD_PX = 270, 22, 30
#: The state timeline fills its lanes with the configured colour at this opacity (on black).
LANE_SHADE = 200 / 255
TOLERANCE, MIN_PIXELS = 20, 40
#: The viewer is stopped (and the test fails) if its picture has not settled by then.
VIEWER_TIMEOUT_S = 90.0


def _required() -> bool:
    return bool(os.environ.get("CI")) or os.environ.get("HIL_REQUIRE_VIEWER") == "1"


@pytest.fixture(scope="module")
def screenshot(tmp_path_factory) -> tuple[np.ndarray, float, float]:
    problem = shot.missing()
    if problem is not None:
        if _required():
            pytest.fail(f"the viewer test must run here (CI / HIL_REQUIRE_VIEWER): {problem}")
        pytest.skip(f"the native viewer cannot start here: {problem}")
    from PIL import Image

    tmp = tmp_path_factory.mktemp("viewer")
    rrd = tmp / "run.rrd"
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "hil.cli", "validate", "--dyno", str(DYNO), "--cycle",
                    "nedc", "--strategy", "even", "--no-regen", "--soc0", "0.9", "--out",
                    str(tmp / "val"), "--rerun", "save", str(rrd)], cwd=ROOT, check=True,
                   capture_output=True, timeout=120)  # fmt: skip
    record_s = time.perf_counter() - t0
    # ~15 s on an idle 2-core machine; the bound is for a viewer that hangs or a loaded machine
    result = shot.screenshot([rrd], tmp / "viewer.png", size_px=SIZE_PX, timeout_s=VIEWER_TIMEOUT_S,
                             log_path=tmp / "viewer.log")  # fmt: skip
    with Image.open(result.path) as img:
        pixels = np.asarray(img.convert("RGB")).astype(np.int16)
    print(f"\nrecording {record_s:.1f} s, viewer settled after {result.render_s:.1f} s "
          f"({result.frames} grabs)")  # fmt: skip
    return pixels, record_s, result.render_s


def _overview_plots(height_px: int, width_px: int) -> list[tuple[rl.View, tuple[slice, slice]]]:
    """Each Overview view with its plot area (rows, columns), legend excluded by the caller."""
    views = [v for v in rl.BLUEPRINT_VIEWS if v.tab == "Overview"]
    rows = [views[i : i + 2] for i in range(0, len(views), 2)]
    shares = [max(v.height for v in row) for row in rows]
    unit = (height_px - GRID_BOTTOM_MARGIN_PX - GRID_TOP_PX) / sum(shares)
    out, y = [], float(GRID_TOP_PX)
    for row, share in zip(rows, shares, strict=True):
        for j, view in enumerate(row):
            x0, x1 = j * width_px // 2, (j + 1) * width_px // 2
            area = (slice(int(y) + TITLE_PX, int(y + share * unit) - X_AXIS_PX),
                    slice(x0 + SIDE_PX, x1 - SIDE_PX))  # fmt: skip
            out.append((view, area))
        y += share * unit
    return out


def _without_legend(plot: np.ndarray, view: rl.View, n_series: int) -> np.ndarray:
    """``plot`` with its legend's corner masked out (set to -1000: matches no colour)."""
    plot = plot.copy()
    h = LEGEND_PAD_PX + LEGEND_ROW_PX * n_series
    rows = slice(0, h) if view.legend.endswith("Top") else slice(plot.shape[0] - h, None)
    cols = slice(0, LEGEND_W_PX) if view.legend.startswith("Left") else slice(-LEGEND_W_PX, None)
    plot[rows, cols] = -1000
    return plot


def _count(plot: np.ndarray, color: tuple[int, int, int]) -> int:
    return int((np.abs(plot - np.array(color)).max(axis=2) <= TOLERANCE).sum())


def _series(view: rl.View) -> list[rl.Channel]:
    out = []
    for ch in rl.CHANNELS:
        for e in view.entities:
            if ch.entity == e or (e.endswith("/**") and ch.entity.startswith(e[:-2])):
                out.append(ch)
    return out


def test_the_screenshot_is_not_blank(screenshot):
    pixels, record_s, render_s = screenshot
    assert pixels.shape == (SIZE_PX[1], SIZE_PX[0], 3)
    grey = pixels.mean(axis=2)
    assert grey.std() > 10  # black (no Composite) or one colour would be ~0
    packed = (pixels[..., 0].astype(np.int32) << 16) | (pixels[..., 1] << 8) | pixels[..., 2]
    assert len(np.unique(packed)) > 500  # distinct colours: plotted data, text, antialiasing
    assert render_s < VIEWER_TIMEOUT_S and record_s < 120


def test_every_overview_view_shows_each_of_its_series(screenshot):
    pixels, _, _ = screenshot
    plots = _overview_plots(*pixels.shape[:2])
    assert len(plots) == 8
    counts: dict[str, dict[str, int]] = {}
    for view, (rows, cols) in plots:
        if view.kind == "states":
            lane = rl.state_lane("vcu/mode")
            assert lane is not None
            plot = pixels[rows, cols]
            shaded = {n: tuple(round(x * LANE_SHADE) for x in c) for _, n, c in lane.states}
            counts[view.title] = {n: _count(plot, c) for n, c in shaded.items()}
            continue
        series = _series(view)
        plot = _without_legend(pixels[rows, cols], view, len(series))
        counts[view.title] = {ch.entity: _count(plot, ch.color) for ch in series}
        # the regions are the views': a colour of no series here is (nearly) absent
        others = {c.color for c in rl.CHANNELS} - {ch.color for ch in series}
        assert max(_count(plot, c) for c in others) < MIN_PIXELS, (view.title, counts)
    print(counts)
    for title, found in counts.items():
        if title.startswith("VCU mode"):
            # no regeneration in this run: driving, braking on the hydraulics, standing
            for mode in ("ELECTRIC", "HYDRAULIC_BRAKE"):
                assert found[mode] >= MIN_PIXELS, (title, found)
            assert found["REGEN_BRAKE"] == 0, (title, found)
            continue
        missing = {e: n for e, n in found.items() if n < MIN_PIXELS}
        assert not missing, f"{title}: series not visible {missing} (all: {found})"
