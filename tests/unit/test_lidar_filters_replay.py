"""Scan filtering and CARMEN replay."""

from __future__ import annotations

import math
import threading
from pathlib import Path

import numpy as np
import pytest

from zenav.services.lidar.filters import FilterConfig, RateMeter, ScanFilter
from zenav.services.lidar.replay import CarmenReplay
from zenav.services.lidar.scan import Scan, ScanSource
from zenav.testing import CSAIL, CSAIL_SCANS


def _scan(ranges: list[float], stamp: float = 0.0) -> Scan:
    r = np.asarray(ranges, dtype=np.float32)
    a = np.linspace(0, 2 * math.pi, r.size, endpoint=False).astype(np.float32)
    return Scan(stamp, a, r, np.arange(r.size, dtype=np.float32))


def test_filter_marks_no_returns_drops_invalid_and_blind_beams_and_counts_them() -> None:
    f = ScanFilter(FilterConfig(min_range=0.2, max_range=10.0))
    out = f.apply(_scan([0.0, np.nan, np.inf, -1.0, 0.1, 0.2, 5.0, 10.0, 12.0]))
    # 0 and +inf (no return) and 12 m (beyond max_range: nothing within it) -> +inf
    assert out.ranges.tolist() == pytest.approx([math.inf, math.inf, 0.2, 5.0, 10.0, math.inf])
    assert out.intensities.tolist() == [0.0, 0.0, 5.0, 6.0, 7.0, 0.0]    # beams stay paired
    h = f.health()
    assert h["no_return"] == 3 and h["beyond_max_range"] == 1
    assert h["dropped_invalid"] == 2 and h["dropped_min_range"] == 1       # NaN, -1; 0.1
    assert h["dropped_beams"] == 3 and h["beams_out"] == 6 and h["scans_without_returns"] == 0


def test_a_revolution_without_any_return_is_a_scan_that_says_so() -> None:
    """Open ground: every beam of the revolution came back empty (RPLidar 0).  The filter
    keeps every beam, as +inf, instead of dropping the scan as empty."""
    f = ScanFilter(FilterConfig(min_range=0.15, max_range=25.0))
    out = f.apply(_scan([0.0] * 360))
    assert len(out) == 360 and np.all(np.isposinf(out.ranges))
    np.testing.assert_array_equal(out.angles, _scan([0.0] * 360).angles)   # every direction seen
    assert f.health()["scans_without_returns"] == 1 and f.health()["no_return"] == 360
    # downsampled, each bin keeps one no-return beam; a return in a bin wins over them
    r = [0.0] * 360
    r[5] = 7.0
    g = ScanFilter(FilterConfig(angular_resolution=math.radians(10)))
    out = g.apply(_scan(r))
    assert len(out) == 36 and out.ranges[0] == pytest.approx(7.0) and np.isposinf(out.ranges[1:]).all()
    assert g.health()["scans_without_returns"] == 0


def test_downsampling_keeps_the_nearest_return_per_bin() -> None:
    n = 360
    r = np.full(n, 5.0)
    r[7] = 1.0                                            # an obstacle in bin 0 (10 beams/bin)
    f = ScanFilter(FilterConfig(angular_resolution=math.radians(10)))
    out = f.apply(_scan(r.tolist()))
    assert len(out) == 36 and 1.0 in out.ranges.tolist()
    assert np.all(np.diff(out.angles) > 0)                # original order kept
    assert f.stats.dropped_downsample == 324


def test_filter_config_rejects_nonsense() -> None:
    with pytest.raises(ValueError):
        FilterConfig(min_range=5, max_range=1)
    with pytest.raises(ValueError):
        FilterConfig(max_range=math.nan)
    with pytest.raises(ValueError):
        Scan(0.0, np.zeros(3, np.float32), np.zeros(2, np.float32), np.zeros(3, np.float32))


def test_rate_meter() -> None:
    m = RateMeter(window=5)
    for k in range(10):
        m.tick(k * 0.1)
    m.tick(math.nan)
    assert m.rate_hz == pytest.approx(10.0)


def test_replay_of_mit_csail_yields_every_scan_of_361_beams() -> None:
    src = CarmenReplay(CSAIL, speed=math.inf)
    assert isinstance(src, ScanSource)
    scans = list(src.scans())
    assert len(scans) == CSAIL_SCANS
    assert all(len(s) == 361 for s in scans)
    s0 = scans[0]
    assert s0.angles[0] == pytest.approx(-math.pi / 2) and s0.angles[-1] == pytest.approx(math.pi / 2)
    assert s0.ranges[0] == pytest.approx(1.40) and s0.ranges[24] == 0.0   # 81.91 = no return
    stamps = np.array([s.stamp for s in scans])
    assert np.all(np.diff(stamps) >= 0) and src.health()["scans"] == CSAIL_SCANS


def test_replay_paces_at_scaled_speed(tmp_path: Path) -> None:
    log = tmp_path / "mini.clf"
    line = "FLASER 3 1.0 2.0 3.0 0 0 0 0 0 0 {t} host {t}\n"
    log.write_text("".join(line.format(t=100.0 + 0.5 * k) for k in range(5)))
    now = [0.0]
    slept: list[float] = []

    class FakeStop(threading.Event):
        def wait(self, timeout: float | None = None) -> bool:   # advances simulated time
            slept.append(float(timeout or 0.0))
            now[0] += float(timeout or 0.0)
            return False

    src = CarmenReplay(log, speed=2.0, restamp=True, clock=lambda: now[0], wall_clock=lambda: 1000.0)
    src._stop = FakeStop()
    scans = list(src.scans())
    assert [s.stamp for s in scans] == pytest.approx([1000.0, 1000.25, 1000.5, 1000.75, 1001.0])
    assert sum(slept) == pytest.approx(1.0)               # 2 s of log at 2x


def test_replay_close_stops_a_looping_source() -> None:
    src = CarmenReplay(CSAIL, speed=math.inf, loop=True)
    n = 0
    for _ in src.scans():
        n += 1
        if n == CSAIL_SCANS + 100:
            src.close()
    assert n == CSAIL_SCANS + 100 and src.health()["passes"] == 1


def test_flaser_beam_spacing_follows_the_beam_count():
    """361 beams: 0.5 deg over the closed half circle (MIT CSAIL); 180 beams: 1 deg from -90 deg
    without the last beam (ACES, per tests/data/slam/README.md)."""
    import math

    from zenav.recording.carmen import _flaser_angles
    a = _flaser_angles(361)
    assert math.degrees(a[0]) == pytest.approx(-90) and math.degrees(a[-1]) == pytest.approx(90)
    assert math.degrees(a[1] - a[0]) == pytest.approx(0.5, abs=1e-4)
    b = _flaser_angles(180)
    assert math.degrees(b[1] - b[0]) == pytest.approx(1.0, abs=1e-4)
    assert math.degrees(b[-1]) == pytest.approx(89.0, abs=1e-4)
