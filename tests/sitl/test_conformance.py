"""Conformance: the same MAVLink client steps (zenav.sim.conformance.probe) against the
emulated ArduCopter and against ArduCopter SITL, both in the pybullet world.  The table of every
observation is printed; a check that matters and fails fails the test."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from zenav.sim import conformance as cf

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]


def test_the_emulator_answers_a_client_as_arducopter_sitl_does(sitl_binary: str, tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    emulator = cf.probe_emulator(time_scale=4.0, say=print)
    sitl = cf.probe_sitl(sitl_binary, speedup=4.0, say=print)
    rows = cf.compare(emulator, sitl)
    text = cf.table(rows)
    (tmp_path / "conformance.json").write_text(json.dumps({"emulator": emulator, "sitl": sitl}, indent=2))
    (tmp_path / "conformance.md").write_text(text + "\n")
    with capsys.disabled():
        diffs = [r for r in rows if r.differs]
        print(f"\nconformance: {len(rows)} checks, {len(diffs)} differences "
              f"({sum(r.matters for r in diffs)} of them in checks that matter); table in {tmp_path}\n{text}")
    failed = [r for r in rows if not r.ok]
    assert not failed, "checks that matter failed:\n" + cf.table(failed)
