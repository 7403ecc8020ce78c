"""ROS ``map_server`` maps (YAML + PGM/PNG) to and from zenav occupancy grids: the one reader
and writer (the mapper exports its map with it, the planner's benchmarks and the sim mission
read and write maps with it).

Follows the map_server format (http://wiki.ros.org/map_server): the YAML names the ``image``
(relative to the YAML), ``resolution`` (m/cell), ``origin`` [x, y, yaw] of the lower-left pixel,
``negate``, ``occupied_thresh``, ``free_thresh`` and optionally ``mode`` (trinary | scale | raw).
With ``negate: 0`` a pixel's occupancy probability is ``p = (255 - v) / 255`` (dark = occupied).
Trinary: ``p > occupied_thresh`` -> 100, ``p < free_thresh`` -> 0, otherwise -1 (unknown).
Scale: as trinary but values between the thresholds scale linearly to 0..99.  Raw: the pixel
value itself (255 -> unknown).  Image row 0 is the top of the map, so rows are flipped to the
zenav convention (grid row 0 at ``origin`` y, rows growing north).  A non-zero origin yaw is
refused (zenav grids are axis-aligned).
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np


class MapFormatError(ValueError):
    """A map file is missing, malformed or uses an unsupported feature."""


@dataclass(frozen=True)
class GridMap:
    """A zenav occupancy grid with its geometry: int8 cells (-1 unknown, 0..100 occupancy),
    row 0 at ``origin`` y, rows growing north, ``resolution`` metres per cell."""

    grid: np.ndarray  # int8 (H, W): -1 unknown, 0..100 percent
    resolution: float
    origin: tuple[float, float]


# -- minimal YAML (map_server files are flat "key: value" maps) -----------------------------
def _parse_scalar(text: str) -> object:
    text = text.strip()
    if text.startswith("[") and text.endswith("]"):
        return [_parse_scalar(t) for t in text[1:-1].split(",") if t.strip()]
    if len(text) >= 2 and text[0] == text[-1] and text[0] in "'\"":
        return text[1:-1]
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    return text


def parse_map_yaml(text: str) -> dict[str, object]:
    """Parse the flat YAML of a map_server file (comments, quotes, ``[a, b, c]`` lists)."""
    out: dict[str, object] = {}
    for n, line in enumerate(text.splitlines(), 1):
        line = re.sub(r"\s+#.*$", "", line).rstrip()
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        if ":" not in line:
            raise MapFormatError(f"line {n}: expected 'key: value', got {line!r}")
        key, value = line.split(":", 1)
        out[key.strip()] = _parse_scalar(value)
    return out


# -- images ------------------------------------------------------------------------------
def read_pgm(path: Path) -> np.ndarray:
    """Read a binary (P5) or ASCII (P2) PGM with maxval <= 255 as uint8 (H, W), row 0 on top."""
    data = path.read_bytes()
    tokens: list[bytes] = []
    pos = 0
    while len(tokens) < 4:  # magic, width, height, maxval (comments allowed)
        m = re.compile(rb"\s*(#[^\n]*\n\s*)*([^\s#]+)").match(data, pos)
        if m is None:
            raise MapFormatError(f"{path}: truncated PGM header")
        tokens.append(m.group(2))
        pos = m.end()
    magic, w, h, maxval = tokens[0], int(tokens[1]), int(tokens[2]), int(tokens[3])
    if maxval <= 0 or maxval > 255:
        raise MapFormatError(f"{path}: PGM maxval {maxval} unsupported (need 1..255)")
    if magic == b"P5":
        raw = np.frombuffer(data, dtype=np.uint8, count=w * h, offset=pos + 1)
    elif magic == b"P2":
        raw = np.array(data[pos:].split()[: w * h], dtype=np.int64)
    else:
        raise MapFormatError(f"{path}: not a PGM (magic {magic!r})")
    if raw.size != w * h:
        raise MapFormatError(f"{path}: expected {w * h} pixels, got {raw.size}")
    img = raw.reshape(h, w).astype(np.float64) * (255.0 / maxval)
    return np.rint(img).astype(np.uint8)


def _read_image(path: Path) -> np.ndarray:
    if not path.is_file():
        raise MapFormatError(f"map image {path} not found")
    if path.suffix.lower() == ".pgm":
        return read_pgm(path)
    if path.suffix.lower() == ".png":
        import matplotlib.image as mpimg  # only needed for PNG maps

        img = np.asarray(mpimg.imread(str(path)))
        if img.dtype != np.uint8:
            img = np.rint(np.clip(img, 0, 1) * 255).astype(np.uint8)
        if img.ndim == 3:  # map_server averages colour channels (alpha ignored here)
            img = np.rint(img[..., :3].mean(axis=2)).astype(np.uint8)
        return img
    raise MapFormatError(f"unsupported map image type {path.suffix!r} (use .pgm or .png)")


# -- load / save -------------------------------------------------------------------------
def _number(meta: dict[str, object], key: str, default: float | None = None) -> float:
    value = meta.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise MapFormatError(f"map YAML: {key!r} must be a finite number, got {value!r}")
    return float(value)


def pixels_to_grid(img: np.ndarray, negate: bool, occupied_thresh: float, free_thresh: float,
                   mode: str = "trinary") -> np.ndarray:
    """map_server pixel interpretation -> int8 grid in image orientation (row 0 on top)."""
    v = img.astype(np.float64)
    if mode == "raw":
        return np.where(img == 255, -1, np.clip(img, 0, 100)).astype(np.int8)
    p = v / 255.0 if negate else (255.0 - v) / 255.0
    grid = np.full(img.shape, -1, dtype=np.int8)
    grid[p > occupied_thresh] = 100
    grid[p < free_thresh] = 0
    if mode == "scale":
        mid = (p >= free_thresh) & (p <= occupied_thresh)
        grid[mid] = np.rint(99.0 * (p[mid] - free_thresh) / (occupied_thresh - free_thresh)).astype(np.int8)
    elif mode != "trinary":
        raise MapFormatError(f"map YAML: unknown mode {mode!r}")
    return grid


def load_map(yaml_path: str | Path) -> GridMap:
    """Load a map_server YAML and its image as a zenav :class:`GridMap`."""
    yaml_path = Path(yaml_path)
    if not yaml_path.is_file():
        raise MapFormatError(f"map YAML {yaml_path} not found")
    meta = parse_map_yaml(yaml_path.read_text())
    image = meta.get("image")
    if not isinstance(image, str) or not image:
        raise MapFormatError(f"{yaml_path}: 'image' must name the map image")
    resolution = _number(meta, "resolution")
    if resolution <= 0:
        raise MapFormatError(f"{yaml_path}: resolution must be > 0")
    origin = meta.get("origin", [0.0, 0.0, 0.0])
    if not isinstance(origin, list) or len(origin) not in (2, 3) or not all(
            isinstance(o, (int, float)) and math.isfinite(o) for o in origin):
        raise MapFormatError(f"{yaml_path}: origin must be [x, y, yaw], got {origin!r}")
    if len(origin) == 3 and abs(float(origin[2])) > 1e-9:
        raise MapFormatError(f"{yaml_path}: rotated maps (origin yaw {origin[2]}) are not supported")
    occ = _number(meta, "occupied_thresh", 0.65)
    free = _number(meta, "free_thresh", 0.196)
    if not 0 <= free < occ <= 1:
        raise MapFormatError(f"{yaml_path}: need 0 <= free_thresh < occupied_thresh <= 1")
    negate = bool(int(_number(meta, "negate", 0)))
    mode = str(meta.get("mode", "trinary"))
    img = _read_image((yaml_path.parent / image).resolve())
    grid = pixels_to_grid(img, negate, occ, free, mode)[::-1].copy()  # row 0 = south
    return GridMap(grid, resolution, (float(origin[0]), float(origin[1])))


def save_map(yaml_path: str | Path, grid_map: GridMap, image_name: str | None = None,
             comment: str = "") -> Path:
    """Write a map_server YAML + binary PGM (trinary: 0 occupied, 254 free, 205 unknown), each
    atomically (a reader never sees half a map).  Returns the YAML's path.

    Cells with occupancy >= 65 % are written occupied, <= 19 % free, the rest unknown, matching
    the thresholds written to the YAML, so :func:`load_map` returns 100 / 0 / -1 for them.
    ``comment`` goes into the PGM header.
    """
    yaml_path = Path(yaml_path)
    grid = np.asarray(grid_map.grid)
    if grid.ndim != 2:
        raise ValueError(f"grid must be 2-D, got {grid.shape}")
    image_name = image_name or yaml_path.with_suffix(".pgm").name
    img = np.full(grid.shape, 205, dtype=np.uint8)
    img[(grid >= 0) & (grid <= 19)] = 254
    img[grid >= 65] = 0
    img = img[::-1]  # image row 0 = north
    h, w = img.shape
    note = "".join(f"# {line}\n" for line in comment.splitlines())
    atomic_write(yaml_path.parent / image_name, f"P5\n{note}{w} {h}\n255\n".encode() + img.tobytes())
    ox, oy = grid_map.origin
    atomic_write(yaml_path, (
        f"image: {image_name}\nresolution: {grid_map.resolution!r}\n"
        f"origin: [{float(ox)!r}, {float(oy)!r}, 0.0]\nnegate: 0\n"
        f"occupied_thresh: 0.65\nfree_thresh: 0.196\nmode: trinary\n").encode())
    return yaml_path


def atomic_write(path: Path, data: bytes | Callable[[BinaryIO], object]) -> None:
    """Write ``data`` (bytes, or a function writing to the open file) to ``path`` through a
    temporary file in the same folder and a rename: a reader never sees half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            if callable(data):
                data(fh)
            else:
                fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
