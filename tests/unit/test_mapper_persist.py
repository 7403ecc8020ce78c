"""Save / restart / resume of the full mapper state, and map exports."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from zenav.occupancy import load_map, parse_map_yaml, read_pgm
from zenav.services.mapper import persist
from zenav.services.mapper.persist import export_map_server, export_png, load_state, save_state
from zenav.services.mapper.slam import HectorSlam, SlamConfig
from zenav.services.mapper.synthetic import (
    OFFICE_PLACEMENT,
    beam_angles,
    cast_scan,
    loop_trajectory,
    office_world,
    transform_poses,
)

pytestmark = pytest.mark.timeout(90)

WORLD = office_world().transformed(OFFICE_PLACEMENT)
ANGLES = beam_angles(360)
TRUTH = transform_poses(OFFICE_PLACEMENT, loop_trajectory(60))
SCANS = [cast_scan(WORLD, p, ANGLES, max_range=30.0) for p in TRUTH]
CFG = SlamConfig(initial_size_m=12.0)


def _feed(slam: HectorSlam, lo: int, hi: int) -> list[np.ndarray]:
    return [slam.process(SCANS[i], ANGLES, 0.1 * i, odom_prior=TRUTH[i], max_range=30.0)[0]
            for i in range(lo, hi)]


def test_resumed_mapper_continues_exactly_like_an_uninterrupted_one(tmp_path: Path) -> None:
    straight = HectorSlam(CFG, initial_pose=tuple(TRUTH[0]))
    poses_straight = _feed(straight, 0, 60)

    first = HectorSlam(CFG, initial_pose=tuple(TRUTH[0]))
    _feed(first, 0, 30)
    f = tmp_path / "state" / "mapper.npz"
    save_state(first, f)
    del first                                             # "restart"
    resumed = load_state(f, CFG)
    assert resumed.scans_processed == 30
    poses_resumed = _feed(resumed, 30, 60)
    for a, b in zip(poses_straight[30:], poses_resumed):
        assert np.allclose(a, b, atol=1e-9)
    for ga, gb in zip(straight.maps.levels, resumed.maps.levels):
        assert ga.origin_cells == gb.origin_cells
        assert np.array_equal(ga.logodds, gb.logodds)
    assert resumed.map_updates == straight.map_updates
    assert list(tmp_path.joinpath("state").iterdir()) == [f]   # no temporary left


def test_the_graph_slam_resumes_its_pose_graph_and_continues_alike(tmp_path: Path) -> None:
    """The loop-closing mapper restarted mid-loop: the resumed one has the same keyframes,
    edges, loop closures and live map, and goes on as the uninterrupted one does."""
    from zenav.services.mapper.backend import BackendConfig, GraphSlam
    from zenav.services.mapper.persist import load_graph_state

    def feed(g: GraphSlam, lo: int, hi: int) -> list[np.ndarray]:
        out = []
        for i in range(lo, hi):
            out.append(g.process(SCANS[i % 60], ANGLES, 0.1 * i, odom_prior=TRUTH[i % 60], max_range=30.0)[0])
            if g.redraw_due:
                g.redraw()
        return out

    be = BackendConfig(submap_nodes=5)
    straight = GraphSlam(CFG, be, initial_pose=tuple(TRUTH[0]), draw_map=True, keep_trajectory=False)
    poses_straight = feed(straight, 0, 150)
    first = GraphSlam(CFG, be, initial_pose=tuple(TRUTH[0]), draw_map=True, keep_trajectory=False)
    feed(first, 0, 100)
    f = tmp_path / "mapper.npz"
    save_state(first, f)
    resumed = load_graph_state(f, CFG, be, draw_map=True, keep_trajectory=False)
    assert len(resumed.node_front) == len(first.node_front) > 20
    assert resumed.loop_closures == first.loop_closures and resumed.graph.loops == first.graph.loops
    assert len(resumed.graph.edges) == len(first.graph.edges)
    # rebuilt from its edges, the graph converges a little further than the incremental one had
    np.testing.assert_allclose(resumed.graph.poses(), first.graph.poses(), atol=5e-3)
    assert np.array_equal(resumed.live_map.to_int8(), resumed.corrected_map().finest.to_int8())
    first_closures = first.loop_closures
    del first
    poses_resumed = feed(resumed, 100, 150)
    truth = np.array([TRUTH[i % 60] for i in range(100, 150)])
    err_straight = np.hypot(*(np.array(poses_straight[100:])[:, :2] - truth[:, :2]).T)
    err_resumed = np.hypot(*(np.array(poses_resumed)[:, :2] - truth[:, :2]).T)
    assert err_resumed.max() < err_straight.max() + 0.02, (err_straight.max(), err_resumed.max())
    assert np.abs(np.array(poses_straight[100:]) - np.array(poses_resumed)).max() < 0.05
    assert resumed.loop_closures >= straight.loop_closures - 2 and resumed.loop_closures > first_closures
    # an older file (a front end's, no graph) resumes its map with a new graph
    save_state(resumed.front, f)
    again = load_graph_state(f, CFG, be, draw_map=True)
    assert len(again.node_front) == 0 and again.live_map.n_tiles == resumed.front.maps.finest.n_tiles


def test_a_failed_save_leaves_the_previous_file_intact(tmp_path: Path) -> None:
    slam = HectorSlam(CFG, initial_pose=tuple(TRUTH[0]))
    _feed(slam, 0, 5)
    f = tmp_path / "mapper.npz"
    save_state(slam, f)
    before = f.read_bytes()

    def broken(fh) -> None:
        fh.write(b"half a file")
        raise OSError("disk full")

    with pytest.raises(OSError):
        persist.atomic_write(f, broken)      # what save_state writes through
    assert f.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["mapper.npz"]
    assert load_state(f, CFG).scans_processed == 5


def test_resume_refuses_a_state_that_does_not_fit_the_config(tmp_path: Path) -> None:
    slam = HectorSlam(CFG, initial_pose=tuple(TRUTH[0]))
    _feed(slam, 0, 2)
    f = tmp_path / "m.npz"
    save_state(slam, f)
    with pytest.raises(ValueError):
        load_state(f, SlamConfig(levels=2))
    with pytest.raises(ValueError):
        load_state(f, SlamConfig(finest_resolution=0.1))
    junk = tmp_path / "junk.npz"
    np.savez(junk, a=np.zeros(3))
    with pytest.raises(ValueError):
        load_state(junk, CFG)


def test_map_server_export_roundtrip(tmp_path: Path) -> None:
    slam = HectorSlam(CFG, initial_pose=tuple(TRUTH[0]))
    _feed(slam, 0, 10)
    g = slam.maps.finest
    pgm = export_map_server(g, tmp_path / "map.yaml")
    meta = parse_map_yaml((tmp_path / "map.yaml").read_text())
    assert meta["image"] == "map.pgm" and meta["resolution"] == g.resolution
    assert meta["origin"] == [g.origin[0], g.origin[1], 0.0]
    back = load_map(tmp_path / "map.yaml")          # what the planner reads: 100 / 0 / -1
    cells = g.to_int8()
    assert np.array_equal(back.grid == 100, cells >= 65) and np.array_equal(back.grid == 0, (cells >= 0) & (cells <= 19))
    assert np.array_equal(back.grid == -1, (cells < 0) | ((cells > 19) & (cells < 65)))
    img = read_pgm(pgm)
    cells = g.to_int8()[::-1]                              # image rows run north to south
    assert img.shape == cells.shape
    assert np.all(img[cells < 0] == 205)
    assert np.all(img[cells >= 65] == 0)
    assert np.all(img[(cells >= 0) & (cells <= 19)] == 254)


def test_png_export_writes_an_image(tmp_path: Path) -> None:
    import matplotlib.image as mpimg

    slam = HectorSlam(CFG, initial_pose=tuple(TRUTH[0]))
    poses = _feed(slam, 0, 10)
    out = export_png(slam.maps.finest, tmp_path / "map.png", trajectory=np.array(poses))
    img = mpimg.imread(out)
    assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100


def test_a_sparse_map_far_out_saves_its_tiles_only_and_exports(tmp_path: Path) -> None:
    """A map on negative coordinates, with two areas 300 m apart: the state file holds the
    tiles seen (not the box between them); map_server and PNG exports place it right."""
    import json

    shift = np.array([-412.3, -97.6, 0.0])
    slam = HectorSlam(CFG, initial_pose=tuple(TRUTH[0] + shift))
    for i in range(0, 20):
        slam.process(SCANS[i], ANGLES, 0.1 * i, odom_prior=TRUTH[i] + shift, max_range=30.0)
    g = slam.maps.finest
    n_near = g.n_tiles
    g.update((-112.3, -97.6), np.array([[-100.0, -97.6], [-112.3, -85.0]]))   # 300 m east
    assert g.n_tiles < n_near + 20 and g.shape[1] * g.resolution > 300
    f = tmp_path / "m.npz"
    save_state(slam, f)
    with np.load(f) as z:
        assert z["level0_tiles"].shape == (g.n_tiles, 2)
        assert z["level0_logodds"].shape == (g.n_tiles, 64, 64)
        assert json.loads(bytes(z["meta"]).decode())["version"] == persist.STATE_VERSION == 3
    back = load_state(f, CFG)
    for ga, gb in zip(slam.maps.levels, back.maps.levels):
        assert ga.origin_cells == gb.origin_cells and np.array_equal(ga.logodds, gb.logodds)
    pgm = export_map_server(g, tmp_path / "map.yaml")
    ox, oy = g.origin
    assert ox < -412 and parse_map_yaml((tmp_path / "map.yaml").read_text())["origin"] == [ox, oy, 0.0]
    img = read_pgm(pgm)
    assert img.shape == g.shape
    out = export_png(g, tmp_path / "map.png")
    assert out.stat().st_size > 5000


def test_a_version_1_state_file_still_resumes(tmp_path: Path) -> None:
    """Files written before the map went sparse (one dense array per level) load into tiles."""
    import json

    slam = HectorSlam(CFG, initial_pose=tuple(TRUTH[0]))
    _feed(slam, 0, 12)
    arrays = {}
    for k, g in enumerate(slam.maps.levels):
        arrays[f"level{k}_logodds"] = g.logodds
        arrays[f"level{k}_origin_cells"] = np.array(g.origin_cells, dtype=np.int64)
        arrays[f"level{k}_resolution"] = np.array(g.resolution)
    st = slam.state()
    meta = {"version": 1, "levels": 3, "last_stamp": st["last_stamp"], "map_updates": st["map_updates"],
            "scans_processed": st["scans_processed"], "rejected": st["rejected"]}
    arrays.update(pose=st["pose"], has_last_update_pose=np.array(True),
                  last_update_pose=st["last_update_pose"], has_last_odom=np.array(True),
                  last_odom=st["last_odom"], meta=np.frombuffer(json.dumps(meta).encode(), np.uint8))
    f = tmp_path / "v1.npz"
    np.savez_compressed(f, **arrays)
    back = load_state(f, CFG)
    for ga, gb in zip(slam.maps.levels, back.maps.levels):
        assert ga.origin_cells == gb.origin_cells and np.array_equal(ga.logodds, gb.logodds)
    assert back.scans_processed == 12
