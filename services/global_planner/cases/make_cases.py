"""Regenerate the benchmark's default cases from the simulator's worlds.

Each case is a world rasterised by :func:`zenav.sim.world.rasterize` at the flight altitude and
saved as a ROS map_server YAML + PGM next to this script, plus one entry in ``cases.json``
({"name", "map_yaml", "start", "goal", "inflate_m"}).  The paper-like case comes from
``paper-like.toml`` in this folder (the seed's Gazebo test redrawn), the others from the
simulator's built-in scenarios.

Run: ``.venv/bin/python -m zenav.services.global_planner.cases.make_cases``
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from zenav.services.global_planner.maps import GridMap, save_map
from zenav.sim.world import load_world, rasterize

HERE = Path(__file__).resolve().parent
RESOLUTION_M = 0.05
#: (case name, world name or path, inflation radius m = vehicle radius + margin)
CASES: list[tuple[str, str, float]] = [
    ("paper-like", str(HERE / "paper-like.toml"), 0.5),
    ("paper-truck", "paper-truck", 0.6),
    ("corridor", "corridor", 0.6),
    ("forest", "forest", 0.6),
    ("paper-room", "paper-room", 0.6),
]


def build_case(name: str, world_ref: str, inflate_m: float) -> dict[str, object]:
    """Rasterise one world, write ``<name>.yaml``/``.pgm``, return its cases.json entry."""
    world = load_world(world_ref)
    occ = rasterize(world, RESOLUTION_M)
    grid = np.where(occ.occupied, 100, 0).astype(np.int8)
    save_map(HERE / f"{name}.yaml", GridMap(grid, occ.resolution, occ.origin))
    return {"name": name, "map_yaml": f"{name}.yaml", "start": list(world.start_xy),
            "goal": list(world.goal_xy), "inflate_m": inflate_m}


def main() -> int:
    entries = [build_case(*c) for c in CASES]
    (HERE / "cases.json").write_text(json.dumps(entries, indent=2) + "\n")
    for e in entries:
        print(f"{e['name']}: {e['map_yaml']} start {e['start']} goal {e['goal']} inflate {e['inflate_m']} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
