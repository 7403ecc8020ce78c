"""ArduCopter SITL flies on zenav's lockstep physics (zenav.sim.sitl), driven by plain pymavlink:
arm, take off to 2 m, hover, land, disarm; the autopilot's estimate agrees with the truth."""

from __future__ import annotations

import numpy as np
import pytest

from zenav.sim import conformance as cf
from zenav.sim.settings import SimSettings
from zenav.sim.sitl import SitlConfig, make_sitl_runner
from zenav.sim.world import load_world

pytestmark = [pytest.mark.slow, pytest.mark.timeout(400)]


def test_arm_takeoff_hover_and_land_on_the_lockstep_physics(sitl_binary: str) -> None:
    conn, port = cf.listen()
    runner = make_sitl_runner(load_world("paper-truck", seed=0), 0,
                              SitlConfig(binary=sitl_binary, speedup=4.0, mavlink_target=("127.0.0.1", port),
                                         params=SimSettings().params()))
    truth: list[tuple[float, float, float, float, float, float]] = []
    runner.add_truth_hook(lambda t: truth.append((t.stamp, *t.position, t.rpy[0], t.rpy[1])))
    events: list = []
    runner.add_event_hook(events.append)
    try:
        runner.start()
        c = cf.Client(conn, wall_timeout_s=300.0)
        while c.heartbeat is None:
            c.pump(0.2)
        assert c.first_heartbeat.autopilot == cf.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        c.request_streams()
        # cold start: arming is refused until the EKF uses GPS, then accepted in GUIDED
        armed = False
        while not armed and c.t < 150.0:
            c.set_mode(cf.GUIDED)
            armed = c.command(cf.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == cf.ACCEPTED
            if not armed:
                c.sleep(2.0)
        assert armed, c.texts[-5:]
        assert c.command(cf.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0)[0] == cf.ACCEPTED
        assert c.until(lambda: (c.altitude or 0.0) > 1.9, 20.0), c.altitude
        c.sleep(4.0)                                  # settle
        t0 = c.t
        c.sleep(6.0)                                  # hover
        hover = np.array([r for r in truth if r[0] >= t0])
        rest = runner.sim.rest_height
        assert len(hover) > 50
        z = hover[:, 3] - rest                        # height above the start, as the autopilot counts it
        assert abs(float(np.mean(z)) - 2.0) < 0.25 and float(np.std(z)) < 0.05, (z.mean(), z.std())
        drift = np.hypot(hover[:, 1] - hover[0, 1], hover[:, 2] - hover[0, 2])
        assert float(drift.max()) < 0.3
        assert float(np.abs(hover[:, 4:6]).max()) < np.radians(3.0)   # level
        # the autopilot's estimate (LOCAL_POSITION_NED from home) is the truth from the start
        p = runner.sim.truth().position - runner.home_enu
        assert np.allclose([c.local.y, c.local.x, -c.local.z], p, atol=0.3), (c.local, p)
        assert c.set_mode(cf.LAND)[0] == cf.ACCEPTED
        assert c.until(lambda: not c.armed, 40.0), "LAND did not disarm"
        assert runner.sim.truth().on_ground
        assert not [e for e in events if e.kind in ("collision", "hard_landing")], events
        assert runner.duplicates == 0 and runner.bad_packets == 0 and runner.frames > 0
    finally:
        runner.close()
        conn.close()
    assert runner.process.workdir is None and not runner.process.alive
