"""Regenerate the benchmark's default cases from the simulator's worlds.

Each case is a world rasterised by :func:`zenav.sim.world.rasterize` at the flight altitude and
saved as a ROS map_server YAML + PGM next to this script, plus one entry in ``cases.json``
({"name", "map_yaml", "start", "goal", "inflate_m"}).  The paper-like case comes from
``paper-like.toml`` in this folder (the seed's Gazebo test redrawn), the others from the
simulator's built-in scenarios.  The large cases (1000 x 1000 cells, 100 m square) are not stored
as images: their entries carry a ``generate`` table that :mod:`.generate` turns into the same grid
on every machine (seeded), and ``unknown`` says how their unknown cells read.

Run: ``.venv/bin/python -m zenav.services.global_planner.cases.make_cases``
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from zenav.occupancy import GridMap, save_map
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


#: The generated cases: (name, generate table, start, goal, unknown cells read as).  Start and goal
#: sit in opposite corners (or sides), so every route crosses the whole map.
GENERATED: list[tuple[str, dict[str, object], list[float], list[float], str]] = [
    ("maze-1000", {"kind": "maze", "seed": 1, "cell_m": 4.0}, [2.0, 2.0], [98.0, 98.0], "free"),
    ("rooms-1000", {"kind": "rooms", "seed": 2, "room_m": 10.0, "door_m": 1.6, "open_walls": 0.05},
     [5.0, 5.0], [95.0, 95.0], "free"),
    ("field-1000", {"kind": "field", "seed": 3}, [2.0, 2.0], [98.0, 98.0], "free"),
    ("maze-unknown-1000", {"kind": "maze", "seed": 4, "loops": 0.3, "unknown_patches": 15,
                           "unknown_radius_m": 2.5}, [2.5, 2.5], [97.5, 97.5], "occupied"),
    ("field-unknown-1000", {"kind": "field", "seed": 5, "unknown_patches": 40, "unknown_radius_m": 5.0},
     [1.5, 50.0], [98.5, 50.0], "free"),
]
GENERATED_SIZE, GENERATED_RESOLUTION_M, GENERATED_INFLATE_M = 1000, 0.1, 0.6


def generated_entries() -> list[dict[str, object]]:
    """The cases.json entries of :data:`GENERATED`."""
    return [{"name": name, "generate": {**spec, "size": GENERATED_SIZE, "resolution": GENERATED_RESOLUTION_M},
             "start": start, "goal": goal, "inflate_m": GENERATED_INFLATE_M, "unknown": unknown}
            for name, spec, start, goal, unknown in GENERATED]


def build_case(name: str, world_ref: str, inflate_m: float) -> dict[str, object]:
    """Rasterise one world, write ``<name>.yaml``/``.pgm``, return its cases.json entry."""
    world = load_world(world_ref)
    occ = rasterize(world, RESOLUTION_M)
    grid = np.where(occ.occupied, 100, 0).astype(np.int8)
    save_map(HERE / f"{name}.yaml", GridMap(grid, occ.resolution, occ.origin))
    return {"name": name, "map_yaml": f"{name}.yaml", "start": list(world.start_xy),
            "goal": list(world.goal_xy), "inflate_m": inflate_m}


def main() -> int:
    entries = [build_case(*c) for c in CASES] + generated_entries()
    (HERE / "cases.json").write_text(json.dumps(entries, indent=2) + "\n")
    for e in entries:
        print(f"{e['name']}: {e.get('map_yaml', 'generated')} start {e['start']} goal {e['goal']} "
              f"inflate {e['inflate_m']} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
