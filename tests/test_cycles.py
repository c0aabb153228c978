"""Drive cycles: vendored data checksums and distances (shared/data/README.md), caps, loader."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.errors import HilError
from hil.sim.config import prepare_cycle
from hil.sim.data_io import DATA_DIR, load_cycle, sha256_of

# From shared/data/README.md: samples, sum of km/h samples, distance, distance capped at 85 km/h.
REFERENCE = {
    "nedc": (1180, 39647.49, 11.013, 10.548),
    "wltc3a": (1801, 83496.9, 23.194, 21.254),
    "wltc3b": (1801, 83758.6, 23.266, 21.327),
}


@pytest.mark.parametrize("name", REFERENCE)
def test_checksums_and_distances(name: str) -> None:
    samples, total, dist, capped = REFERENCE[name]
    c = load_cycle(name)
    assert len(c.speed_kmh) == samples
    assert c.speed_kmh.sum() == pytest.approx(total, abs=0.005)
    assert c.distance_km == pytest.approx(dist, abs=0.0005)
    clipped = prepare_cycle(c, 85.0, "clip")
    assert clipped.distance_km == pytest.approx(capped, abs=0.0005)
    assert clipped.speed_kmh.max() == 85.0


def test_time_above_cap() -> None:
    assert int((load_cycle("nedc").speed_kmh > 85).sum()) == 91
    assert int((load_cycle("wltc3b").speed_kmh > 85).sum()) == 304


def test_wltc_phase_distances() -> None:
    c = load_cycle("wltc3b")
    got = []
    for _, start, end in c.phases:
        sel = (c.time_s >= start) & (c.time_s <= end)
        got.append(np.trapezoid(c.speed_kmh[sel], c.time_s[sel]) / 3600)
    assert got == pytest.approx([3.095, 4.756, 7.162, 8.254], abs=0.001)


def test_3a_3b_differ_only_inside_603_1409() -> None:
    a, b = load_cycle("wltc3a"), load_cycle("wltc3b")
    diff = np.flatnonzero(a.speed_kmh != b.speed_kmh)
    assert diff.min() >= 603 and diff.max() <= 1409


def test_keep_distance_cap_gtr15() -> None:
    c = prepare_cycle(load_cycle("wltc3b"), 85.0, "keep-distance")
    assert c.duration_s == 1882  # 1800 s + 82 s at the cap
    assert c.speed_kmh.max() == 85.0
    assert c.distance_km == pytest.approx(23.266, rel=0.002)


def test_vendored_files_match_provenance() -> None:
    # The vendored copies are byte-identical to the reference data (hashes pinned here).
    readme = (DATA_DIR / "cycles" / "README.md").read_text()
    for f in ("nedc.csv", "wltc_class3a.csv", "wltc_class3b.csv"):
        assert sha256_of(DATA_DIR / "cycles" / f) in readme


def test_interpolation_to_step() -> None:
    c = load_cycle("nedc")
    v = c.at_step(0.1)
    assert len(v) == 11791
    assert v[::10] == pytest.approx(c.speed_kmh)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0, 200, allow_nan=False), min_size=2, max_size=50))
def test_user_csv_round_trip(tmp_path_factory, speeds) -> None:
    p = tmp_path_factory.mktemp("cyc") / "mine.csv"
    pd.DataFrame({"time_s": np.arange(len(speeds)), "speed_kmh": speeds}).to_csv(p, index=False)
    c = load_cycle(str(p))
    assert c.speed_kmh == pytest.approx(speeds)
    assert c.name == "mine"


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("time_s,speed_kmh\n0,0\n1,nan\n", "not a finite number"),
        ("time_s,speed_kmh\n0,0\n0,1\n", "increase strictly"),
        ("t,v\n0,0\n1,1\n", "missing column"),
        ("time_s,speed_kmh\n0,0\n1,-3\n", ">= 0"),
        ("time_s,speed_kmh\n0,0\n", "at least 2"),
    ],
)
def test_bad_cycle_files(tmp_path, text: str, needle: str) -> None:
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(HilError, match=needle) as exc:
        load_cycle(str(p))
    assert str(p) in str(exc.value) and "\n" not in str(exc.value)


def test_unknown_cycle() -> None:
    with pytest.raises(HilError, match="unknown cycle 'ftp75'"):
        load_cycle("ftp75")
