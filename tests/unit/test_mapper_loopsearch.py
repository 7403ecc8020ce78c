"""Loop-closure search (branch and bound over a likelihood image): finds the pose in its window,
exactly as a brute-force search would; refuses a symmetric corridor and a place it never saw."""

from __future__ import annotations

import math

import numpy as np
import pytest

from zenav.services.mapper.loopsearch import LikelihoodImage, SearchWindow, _score, search, structure
from zenav.services.mapper.synthetic import World, beam_angles, cast_scan, office_world, transform_points

ANG = beam_angles(360)


def _points(world: World, pose, max_range=30.0, noise=0.0, seed=0) -> np.ndarray:
    """End points of a scan from ``pose``, in the scan frame (no-return beams dropped)."""
    r = cast_scan(world, np.asarray(pose, float), ANG, max_range=max_range, noise_std=noise,
                  rng=np.random.default_rng(seed)).astype(np.float64)
    keep = r < max_range - 1e-3
    return np.column_stack([r[keep] * np.cos(ANG[keep]), r[keep] * np.sin(ANG[keep])])


def _submap(world: World, poses) -> LikelihoodImage:
    pts = [transform_points(tuple(p), _points(world, p, seed=i)) for i, p in enumerate(poses)]
    return LikelihoodImage(np.vstack(pts), resolution=0.05, blur_cells=2)


def test_finds_the_pose_from_an_estimate_metres_and_degrees_off():
    world = office_world()
    image = _submap(world, [(-2.0, -2.0, 0.0), (-1.0, -1.5, 0.3), (0.0, -1.0, 0.6)])
    truth = np.array([1.0, 0.5, 0.4])
    scan = _points(world, truth, noise=0.01, seed=7)
    initial = truth + np.array([1.6, -1.2, 0.25])                 # drift after a long loop
    r = search(image, scan, initial, SearchWindow(xy_m=2.5, yaw_rad=0.35))
    assert r.ok, r
    assert math.hypot(*(r.pose[:2] - truth[:2])) < 0.06
    assert abs(r.pose[2] - truth[2]) < 0.01
    assert r.score > 0.7 and r.rival == -1.0
    # a window that does not hold the truth finds nothing good enough
    far = search(image, scan, truth + np.array([6.0, 0.0, 0.0]), SearchWindow(xy_m=1.0, yaw_rad=0.1))
    assert not far.ok and far.reason in ("low_score", "ambiguous")


def test_branch_and_bound_is_exact_against_brute_force():
    rng = np.random.default_rng(2)
    world = office_world()
    image = _submap(world, [(0.0, 0.0, 0.0)])
    scan = _points(world, (0.3, -0.2, 0.05), noise=0.02, seed=3)[::3]
    w = SearchWindow(xy_m=0.5, yaw_rad=0.05, min_score=0.0, ambiguity_margin=0.0, min_structure=0.0)
    r = search(image, scan, np.zeros(3), w)
    # brute force over the same lattice of poses
    res = image.resolution
    d_max = max(float(np.percentile(np.hypot(scan[:, 0], scan[:, 1]), 95)), 4 * res)
    dth = math.acos(1.0 - res * res / (2 * d_max * d_max))
    n = int(math.ceil(w.yaw_rad / dth))
    wx = int(math.ceil(w.xy_m / res))
    lvl0 = image.pyramid()[0]
    best = -1.0
    for a in dth * np.arange(-n, n + 1):
        c, s = math.cos(a), math.sin(a)
        X, Y = c * scan[:, 0] - s * scan[:, 1], s * scan[:, 0] + c * scan[:, 1]
        cx = np.floor(X / res).astype(np.int64) - image.cell0[0] + image.pad
        cy = np.floor(Y / res).astype(np.int64) - image.cell0[1] + image.pad
        for oy in range(-wx, wx + 1):
            for ox in range(-wx, wx + 1):
                best = max(best, _score(lvl0, cx, cy, ox, oy))
    assert r.score == pytest.approx(best, abs=1e-12)
    assert rng is not None


def test_a_symmetric_corridor_is_ambiguous_and_refused():
    """Two long parallel walls: a scan fits anywhere along them.  However well it scores, the
    match is refused (a false loop closure would fold the map)."""
    corridor = World(np.array([[-40.0, -1.5, 40.0, -1.5], [-40.0, 1.5, 40.0, 1.5]]))
    image = _submap(corridor, [(x, 0.0, 0.0) for x in np.arange(-6.0, 6.1, 1.0)])
    scan = _points(corridor, (0.0, 0.0, 0.0), max_range=8.0)
    assert structure(scan) < 0.05 < 0.3 < structure(_points(office_world(), (1.0, 0.5, 0.4)))
    r = search(image, scan, np.array([0.8, 0.1, 0.05]), SearchWindow(xy_m=3.0, yaw_rad=0.2, max_range_m=8.0))
    assert not r.ok and r.reason == "degenerate"
    # without the structure test, the search itself finds rivals all along the corridor
    r = search(image, scan, np.array([0.8, 0.1, 0.05]),
               SearchWindow(xy_m=3.0, yaw_rad=0.2, max_range_m=8.0, min_structure=0.0))
    assert r.score > 0.8
    assert not r.ok and r.reason == "ambiguous" and r.rival >= r.score - 0.04


def test_too_few_points_and_bad_images():
    image = _submap(office_world(), [(0.0, 0.0, 0.0)])
    assert search(image, np.zeros((3, 2)), np.zeros(3)).reason == "too_few_points"
    with pytest.raises(ValueError):
        LikelihoodImage(np.zeros((4, 2)), resolution=0.0)
    empty = LikelihoodImage(np.zeros((0, 2)))
    assert empty.image.size > 0 and empty.nbytes > 0
