"""Save / resume the mapper's full state and export maps (pure core, no Zenoh).

* :func:`save_state` / :func:`load_state`: every level's allocated tiles (coordinates on the
  world-anchored tile lattice and their log-odds; memory and file follow the area seen),
  its resolution, the pose, the odometry reference and the counters in one ``.npz``, written
  atomically (temporary file in the same directory, fsync, rename), so a crash mid-write
  leaves the previous file intact.  Version 1 files (one dense array per level) still load.
  Saving a :class:`~.backend.GraphSlam` adds its pose graph (nodes, edges, each node's points
  and rays, submaps, counters: version 3); :func:`load_graph_state` resumes it, and resumes
  an older file's map with a new graph.
* :func:`export_map_server`: ROS ``map_server`` YAML + binary PGM (P5) of a grid (the
  bounding box of its tiles).
* :func:`export_png`: a PNG of a grid (optionally with a trajectory), coarsened
  conservatively (occupied wins) when the map has more cells than the picture pixels.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from zenav.occupancy import atomic_write, coarsen
from zenav.services.mapper.backend import BackendConfig, GraphSlam
from zenav.services.mapper.grid import OccupancyGrid
from zenav.services.mapper.slam import HectorSlam, SlamConfig

STATE_VERSION = 3
READABLE_VERSIONS = (1, 2, 3)
PNG_MAX_PIXELS = 4000
"""export_png coarsens a map wider or taller than this many cells."""


def save_state(slam: HectorSlam | GraphSlam, path: str | Path) -> None:
    """Write the full SLAM state (with a GraphSlam's back end) to ``path`` (.npz) atomically."""
    graph = slam if isinstance(slam, GraphSlam) else None
    slam = slam.front if graph is not None else slam
    st = slam.state()
    arrays: dict[str, np.ndarray] = {}
    for k, g in enumerate(slam.maps.levels):
        arrays[f"level{k}_tiles"] = g.tile_coords()
        arrays[f"level{k}_logodds"] = g.tile_logodds()
        arrays[f"level{k}_resolution"] = np.array(g.resolution)
    meta = {
        "version": STATE_VERSION,
        "levels": len(slam.maps),
        "last_stamp": st["last_stamp"],
        "scans_processed": st["scans_processed"],
        "map_updates": st["map_updates"],
        "rejected": st["rejected"],
    }
    arrays["pose"] = st["pose"]
    arrays["has_last_update_pose"] = np.array(st["last_update_pose"] is not None)
    arrays["last_update_pose"] = (st["last_update_pose"] if st["last_update_pose"] is not None
                                  else np.zeros(3))
    arrays["has_last_odom"] = np.array(st["last_odom"] is not None)
    arrays["last_odom"] = st["last_odom"] if st["last_odom"] is not None else np.zeros(3)
    if graph is not None:
        b_arrays, b_meta = graph.state()
        arrays.update({f"backend_{k}": v for k, v in b_arrays.items()})
        meta["backend"] = b_meta
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    atomic_write(Path(path), lambda fh: np.savez_compressed(fh, **arrays))


def load_state(path: str | Path, config: SlamConfig | None = None) -> HectorSlam:
    """A :class:`HectorSlam` resumed from :func:`save_state` output.

    Raises ValueError when the file does not match ``config`` (levels, resolutions) or
    is not a mapper state file; OSError when it cannot be read.
    """
    cfg = config or SlamConfig()
    with np.load(Path(path), allow_pickle=False) as z:
        try:
            meta = json.loads(bytes(z["meta"]).decode())
        except KeyError as exc:
            raise ValueError(f"{path}: not a mapper state file") from exc
        version = meta.get("version")
        if version not in READABLE_VERSIONS:
            raise ValueError(f"{path}: state version {version}, "
                             f"expected one of {READABLE_VERSIONS}")
        if meta["levels"] != cfg.levels:
            raise ValueError(f"{path}: {meta['levels']} levels, config has {cfg.levels}")
        slam = HectorSlam(cfg, initial_pose=tuple(float(v) for v in z["pose"]))
        for k in range(cfg.levels):
            res = float(z[f"level{k}_resolution"])
            want = cfg.finest_resolution * 2 ** k
            if abs(res - want) > 1e-9:
                raise ValueError(f"{path}: level {k} resolution {res}, config {want}")
            if version == 1:                              # one dense array per level
                oc = z[f"level{k}_origin_cells"]
                g = OccupancyGrid.from_array(z[f"level{k}_logodds"], res,
                                             (int(oc[0]), int(oc[1])), cfg.grid, cfg.grow_chunk)
            else:
                coords, tiles = z[f"level{k}_tiles"], z[f"level{k}_logodds"]
                g = OccupancyGrid.from_tiles(coords, tiles, res, cfg.grid)
                if g.tile != cfg.grow_chunk:              # re-tiled through the dense view
                    g = OccupancyGrid.from_array(g.logodds, res, g.origin_cells, cfg.grid,
                                                 cfg.grow_chunk)
            slam.maps.levels[k] = g
        if bool(z["has_last_update_pose"]):
            slam._last_update_pose = np.array(z["last_update_pose"], dtype=np.float64)
        if bool(z["has_last_odom"]):
            slam._last_odom = np.array(z["last_odom"], dtype=np.float64)
    slam.last_stamp = meta["last_stamp"]
    slam.scans_processed = int(meta["scans_processed"])
    slam.map_updates = int(meta["map_updates"])
    slam.rejected.update(meta["rejected"])
    return slam


def load_graph_state(path: str | Path, config: SlamConfig | None = None,
                     backend: BackendConfig | None = None, draw_map: bool = False,
                     keep_trajectory: bool = True) -> GraphSlam:
    """A :class:`GraphSlam` resumed from :func:`save_state` output: its pose graph when the file
    holds one, else (an older file, a front end's) the map with a new graph.  Errors as
    :func:`load_state`."""
    front = load_state(path, config)
    with np.load(Path(path), allow_pickle=False) as z:
        meta = json.loads(bytes(z["meta"]).decode())
        if "backend" not in meta:
            return GraphSlam(backend=backend, front=front, draw_map=draw_map, keep_trajectory=keep_trajectory)
        arrays = {k[len("backend_"):]: z[k] for k in z.files if k.startswith("backend_")}
    try:
        return GraphSlam.restore(front, arrays, meta["backend"], backend, draw_map, keep_trajectory)
    except (KeyError, TypeError, IndexError) as exc:
        raise ValueError(f"{path}: bad back end state ({exc!r})") from exc


def export_map_server(grid: OccupancyGrid, yaml_path: str | Path) -> Path:
    """Write ``<name>.yaml`` + ``<name>.pgm`` (ROS map_server, trinary; origin is the lower-left
    corner) with :func:`zenav.occupancy.save_map`.  Returns the PGM path."""
    from zenav.occupancy import GridMap, save_map
    yaml_path = Path(yaml_path)
    save_map(yaml_path, GridMap(grid.to_int8(), grid.resolution, tuple(grid.origin)),
             comment=f"zenav mapper, resolution {grid.resolution} m")
    return yaml_path.with_suffix(".pgm")


def export_png(grid: OccupancyGrid, path: str | Path,
               trajectory: np.ndarray | None = None, dpi: int = 100) -> Path:
    """PNG of the grid (white free, black occupied, grey unknown), north up, with an
    optional trajectory (N, 2+) in red."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = grid.to_int8()
    ny, nx = cells.shape
    ox, oy = grid.origin
    ext = (ox, ox + nx * grid.resolution, oy, oy + ny * grid.resolution)
    k = max(1, -(-max(nx, ny) // PNG_MAX_PIXELS))
    if k > 1:
        cells = coarsen(cells, k)
    img = np.where(cells < 0, 0.5, 1.0 - cells.astype(np.float32) / 100.0)
    w = 10.0
    fig, ax = plt.subplots(figsize=(w, max(2.0, w * ny / max(nx, 1))))
    try:
        ax.imshow(img, cmap="gray", vmin=0, vmax=1, origin="lower", extent=ext,
                  interpolation="nearest")
        if trajectory is not None and len(trajectory):
            t = np.asarray(trajectory)
            ax.plot(t[:, 0], t[:, 1], "r-", lw=0.6)
        ax.set_xlabel("x east [m]")
        ax.set_ylabel("y north [m]")
        ax.set_aspect("equal")
        fig.tight_layout()
        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=dpi)
    finally:
        plt.close(fig)
    return out
