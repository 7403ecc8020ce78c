"""Relations metric and the `zenav bench slam` entry point on a synthetic CARMEN log."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from zenav.recording.carmen import Relation
from zenav.services.mapper import bench
from zenav.services.mapper.evaluate import relation_errors
from zenav.services.mapper.slam import compose, relative
from zenav.services.mapper.synthetic import OFFICE_PLACEMENT, cast_scan, loop_trajectory, office_world, transform_poses

pytestmark = pytest.mark.timeout(120)

JSON_KEYS = {"scans", "scans_per_s", "relations_used", "trans_error_m_mean",
             "trans_error_m_std", "rot_error_deg_mean", "rot_error_deg_std"}


def _relations(stamps: np.ndarray, poses: np.ndarray, pairs: list[tuple[int, int]]
               ) -> list[Relation]:
    out = []
    for i, j in pairs:
        r = relative(poses[i], poses[j])
        out.append(Relation(float(stamps[i]), float(stamps[j]), float(r[0]), float(r[1]),
                            float(r[2])))
    return out


def test_relation_errors_are_zero_for_the_truth_and_measure_an_offset() -> None:
    poses = transform_poses(OFFICE_PLACEMENT, loop_trajectory(20))
    stamps = 100.0 + 0.2 * np.arange(20)
    rels = _relations(stamps, poses, [(0, 1), (3, 9), (2, 19)])
    rels.append(Relation(5000.0, 5001.0, 0.0, 0.0, 0.0))         # matches no scan
    e = relation_errors(stamps + 4e-4, poses, rels)                # within the 1e-3 s
    assert e.used == 3 and e.unmatched == 1
    assert np.allclose(e.trans, 0.0, atol=1e-9) and np.allclose(e.rot_deg, 0.0, atol=1e-7)
    # the last pose turned by 1 deg about itself: that relation errs by 1 deg and, in the
    # tests/data/slam/README.md's convention err = est ∘ inverse(rel), by |t - R(1 deg) t| in translation
    bad = poses.copy()
    bad[19] = compose(bad[19], np.array([0.0, 0.0, math.radians(1.0)]))
    e = relation_errors(stamps, bad, rels[:3])
    t = np.array([rels[2].x, rels[2].y])
    c, s_ = math.cos(math.radians(1.0)), math.sin(math.radians(1.0))
    assert e.rot_deg[2] == pytest.approx(1.0)
    assert e.trans[2] == pytest.approx(np.linalg.norm(t - np.array([[c, -s_], [s_, c]]) @ t))
    assert e.trans_in_t2[2] == pytest.approx(0.0, abs=1e-9)   # inverse(rel) ∘ est
    s = e.summary()
    assert set(s) == JSON_KEYS - {"scans", "scans_per_s"}
    assert s["rot_error_deg_mean"] == pytest.approx(1.0 / 3.0)


def _write_log(path: Path, stamps: np.ndarray, poses: np.ndarray) -> None:
    world = office_world().transformed(OFFICE_PLACEMENT)
    n = 361                                                  # 0.5 deg from -90 deg
    ang = (-math.pi / 2 + np.arange(n) * (math.pi / (n - 1))).astype(np.float32)
    rng = np.random.default_rng(5)
    lines = ["# synthetic CARMEN log"]
    for t, p in zip(stamps, poses):
        r = cast_scan(world, p, ang, max_range=81.9, noise_std=0.005, rng=rng)
        od = p + (0.01, -0.01, 0.005)
        rs = " ".join(f"{v:.3f}" for v in r)
        lines.append(f"FLASER {n} {rs} {od[0]:.4f} {od[1]:.4f} {od[2]:.5f} "
                     f"{od[0]:.4f} {od[1]:.4f} {od[2]:.5f} {t:.6f} synth {t:.6f}")
    path.write_text("\n".join(lines) + "\n")


def test_bench_main_writes_the_json_contract_and_a_png(tmp_path: Path) -> None:
    poses = transform_poses(OFFICE_PLACEMENT, loop_trajectory(40))
    stamps = 1000.0 + 0.25 * np.arange(40)
    log = tmp_path / "synth.clf"
    _write_log(log, stamps, poses)
    rel = tmp_path / "synth.relations"
    rels = _relations(stamps, poses, [(i, i + 1) for i in range(39)] + [(0, 30), (5, 35)])
    rel.write_text("".join(f"{r.t1:.6f} {r.t2:.6f} {r.x:.6f} {r.y:.6f} 0 0 0 {r.yaw:.6f}\n"
                           for r in rels))
    out, png = tmp_path / "out.json", tmp_path / "map.png"
    rc = bench.main(["--log", str(log), "--relations", str(rel), "--json", str(out),
                     "--png", str(png), "--synthetic-beams", "400", "--synthetic-scans", "20",
                     "--runs", "1", "--quiet"])
    assert rc == 0
    res = json.loads(out.read_text())
    assert JSON_KEYS <= set(res)
    assert res["scans"] == 40 and res["relations_used"] == 41 and res["scans_per_s"] > 0
    assert res["odometry_prior"] is True
    assert res["trans_error_m_mean"] < 0.05 and res["rot_error_deg_mean"] < 1.0
    assert res["synthetic_beams"] == 400 and res["synthetic_scans_per_s"] > 0
    assert png.stat().st_size > 1000
