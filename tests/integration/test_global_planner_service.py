"""The global planner service between real routers: grid + position + goal in, paths and refusals out."""

from __future__ import annotations

import numpy as np

from zenav import messages as m
from zenav.keys import Keys
from zenav.occupancy import tiles_of_dense
from zenav.services.global_planner.problem import PlanningProblem, ValidityChecker
from zenav.testing import wait_for
from zenav.testing import wall_room as _grid

K = Keys("uav1")
RES = 0.1


def _delta(old: np.ndarray, new: np.ndarray, seq: int) -> m.GridDelta:
    before, after = tiles_of_dense(old, (0, 0), 64), tiles_of_dense(new, (0, 0), 64)
    changed = [(ix, iy, c) for (ix, iy), c in after.items() if not np.array_equal(before.get((ix, iy)), c)]
    return m.GridDelta(seq=seq, base_seq=seq - 1, epoch=0, resolution=RES, tile=64, tiles=changed)


def _status_of(statuses: list[m.PlanStatus], seq: int) -> m.PlanStatus:
    """The status of path ``seq``: status and path travel on two keys, either may come first."""
    st = wait_for(lambda: next((s for s in reversed(statuses) if s.path_seq == seq), None), 5.0)
    assert st is not None, f"no status for path {seq}"
    return st


def _valid(path: np.ndarray, cells: np.ndarray) -> bool:
    pr = PlanningProblem(cells, RES, (0.0, 0.0), tuple(path[0]), tuple(path[-1]), inflation_radius_m=0.6)
    return ValidityChecker(pr).path_valid(path)


def test_plans_improves_refuses_and_replans_when_the_map_blocks_the_path(procs, router_port, bus_factory):
    bus = bus_factory(router_port)
    grid = {"msg": m.Grid(seq=1, resolution=RES, origin=(0.0, 0.0), cells=_grid(True))}
    bus.queryable(K.map_grid, None, lambda _r: grid["msg"], name="grid")      # the mapper's full-grid answer
    paths: list[m.Path] = []
    statuses: list[m.PlanStatus] = []
    bus.subscribe(K.path, m.Path, lambda p, k: paths.append(p))
    bus.subscribe(K.path_status, m.PlanStatus, lambda s, k: statuses.append(s))
    svc = procs.start("run", "global_planner", "--connect", f"tcp/127.0.0.1:{router_port}", name="gp")
    state = bus.publisher(K.fc_state, m.VehicleState)
    goal = bus.publisher(K.goal, m.Goal)

    def answered(gid: int) -> m.PlanStatus | None:
        state.put(m.VehicleState(position=(3.0, 10.0, 1.8)))
        goal.put(m.Goal(goal_id=gid, x=25.0, y=10.0))
        return next((s for s in reversed(statuses) if s.goal_id == gid and s.state != "planning"), None)

    st = wait_for(lambda: answered(1), 30.0, 0.5)
    assert st and st.state == "ok", (statuses, procs.output(svc))
    p1 = paths[-1]
    assert p1.goal_id == 1 and np.allclose(p1.points[-1], (25.0, 10.0))
    assert _valid(np.asarray(p1.points), grid["msg"].cells)
    assert p1.points[:, 1].max() > 14.5                 # it goes through the gap at the top

    # Anytime: the mapper sees a second gap open in the middle.  The path through the top is not
    # blocked, so nothing asks for a replan, but the background improvement finds the shorter
    # way and publishes it.
    deltas = bus.publisher(K.map_grid, m.GridDelta, bulk=True)
    mseq = [1]

    def send(new: np.ndarray | None) -> None:
        """The next map delta, as the mapper sends one every second (None: nothing changed)."""
        mseq[0] += 1
        old = grid["msg"].cells
        if new is None:
            deltas.put(m.GridDelta(seq=mseq[0], base_seq=mseq[0] - 1, epoch=0, resolution=RES, tile=64, tiles=[]))
            new = old
        else:
            deltas.put(_delta(old, new, mseq[0]))
        grid["msg"] = m.Grid(seq=mseq[0], resolution=RES, origin=(0.0, 0.0), cells=new)

    both = _grid(True, middle=True)
    n = len(paths)
    send(both)
    # the rounds may be spent before the delta is in (a loaded machine); the mapper's next
    # deltas arm them again (improve_rearm_s)
    assert wait_for(lambda: len(paths) > n or send(None), 20.0, period_s=1.0), procs.output(svc)[-3000:]
    p2 = paths[-1]
    st = _status_of(statuses, p2.seq)
    assert st.reason.startswith("improved"), st
    assert p2.seq > p1.seq and _valid(np.asarray(p2.points), both) and p2.cost_m < 0.98 * p1.cost_m
    assert np.abs(p2.points[:, 1] - 10.0).max() < 1.0    # straight through the middle gap
    assert not wait_for(lambda: len(paths) > n + 1 or send(None), 7.0, period_s=1.0)  # within the margin: no rounds

    # The middle gap closes again: the path is blocked, a replan goes back through the top.
    top = _grid(True)
    n = len(paths)
    send(top)
    assert wait_for(lambda: len(paths) > n, 10.0), procs.output(svc)
    p3 = paths[-1]
    assert p3.seq > p2.seq and _valid(np.asarray(p3.points), top) and p3.points[:, 1].max() > 14.5
    st = _status_of(statuses, p3.seq)
    assert st.reason.startswith("path_blocked"), st

    # A goal inside the wall is refused with the reason, and the service lives on.
    goal.put(m.Goal(goal_id=2, x=10.1, y=10.0))
    st = wait_for(lambda: next((s for s in statuses if s.goal_id == 2 and s.state != "planning"), None), 10.0)
    assert st and st.state == "refused" and st.code == "goal_blocked" and "known obstacle" in st.reason, statuses[-3:]
    goal.put(m.Goal(goal_id=3, x=600.0, y=10.0))
    st = wait_for(lambda: next((s for s in statuses if s.goal_id == 3 and s.state != "planning"), None), 10.0)
    assert st and st.state == "refused" and st.code == "goal_beyond_radius" and "mission radius" in st.reason
    # ... while a goal far beyond the mapped area is planned towards through unknown space
    goal.put(m.Goal(goal_id=4, x=136.0, y=10.0))
    st = wait_for(lambda: next((s for s in statuses if s.goal_id == 4 and s.state != "planning"), None), 10.0)
    assert st and st.state == "ok" and st.code == "ok", st
    # the status and the path travel on keys of their own: either may arrive first
    assert wait_for(lambda: np.allclose(paths[-1].points[-1], (136.0, 10.0)), 5.0), paths[-1].points[-1]

    # A loop closure moved the map under the path: the correction waits for the delta that
    # completes the corrected map (the next one), then the path is planned again.
    corr = bus.publisher(K.slam_correction, m.SlamCorrection)
    n = len(paths)
    corr.put(m.SlamCorrection(seq=1, loop_closures=1, keyframes=40, shift_m=0.9, newest_shift_m=0.4,
                              region=(40.0, 5.0, 60.0, 15.0), map_seq=mseq[0] + 1,
                              trajectory=np.zeros((0, 3), np.float32)))
    assert not wait_for(lambda: len(paths) > n, 2.0)
    send(None)
    assert wait_for(lambda: len(paths) > n, 10.0), procs.output(svc)[-2000:]
    st = _status_of(statuses, paths[-1].seq)
    assert st.reason.startswith("map_corrected"), st
    # one far from the path changes nothing
    n = len(paths)
    corr.put(m.SlamCorrection(seq=2, loop_closures=2, keyframes=41, shift_m=0.9, newest_shift_m=0.4,
                              region=(40.0, 40.0, 60.0, 50.0), map_seq=mseq[0], trajectory=np.zeros((0, 3), np.float32)))
    assert not wait_for(lambda: len(paths) > n, 2.0)

    # The local planner reports on local/progress that it has made no progress for longer than
    # stalled_replan_s (8 s, a VFH trap): one replan, not one per report; a new stall, another.
    progress = bus.publisher(K.progress, m.Progress)
    n = len(paths)
    for stalled in (2.0, 8.5, 9.0, 9.5):
        progress.put(m.Progress(mode="follow", stalled_s=stalled))
    assert wait_for(lambda: len(paths) > n, 10.0), procs.output(svc)[-2000:]
    st = _status_of(statuses, paths[-1].seq)
    assert st.reason.startswith("stalled"), st
    assert not wait_for(lambda: len(paths) > n + 1, 2.0)
    progress.put(m.Progress(mode="follow", stalled_s=0.0))
    progress.put(m.Progress(mode="avoid", stalled_s=8.2))
    assert wait_for(lambda: len(paths) > n + 1, 10.0), procs.output(svc)[-2000:]
    assert svc.poll() is None
