"""map_server YAML + PGM/PNG loading and saving."""

from __future__ import annotations

import numpy as np
import pytest

from zenav.occupancy import GridMap, MapFormatError, load_map, parse_map_yaml, save_map


def write(tmp_path, yaml: str, img: np.ndarray, name: str = "m.pgm", ascii_pgm: bool = False):
    h, w = img.shape
    if ascii_pgm:
        pixels = " ".join(str(int(v)) for v in img.ravel())
        body = f"P2\n# a comment\n{w} {h}\n255\n{pixels}\n"
        (tmp_path / name).write_text(body)
    else:
        (tmp_path / name).write_bytes(b"P5\n# made by a test\n%d %d\n255\n" % (w, h) + img.astype(np.uint8).tobytes())
    (tmp_path / "m.yaml").write_text(yaml)
    return tmp_path / "m.yaml"


IMG = np.array([[0, 254, 205],
                [254, 254, 254]], dtype=np.uint8)  # top row first (north)
YAML = "image: m.pgm\nresolution: 0.05\norigin: [-1.0, 2.0, 0.0]  # lower-left\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"


@pytest.mark.parametrize("ascii_pgm", [False, True])
def test_load_trinary_and_orientation(tmp_path, ascii_pgm):
    m = load_map(write(tmp_path, YAML, IMG, ascii_pgm=ascii_pgm))
    assert m.resolution == 0.05 and m.origin == (-1.0, 2.0)
    # image top row is the northern (last) grid row
    assert m.grid.dtype == np.int8
    assert m.grid.tolist() == [[0, 0, 0], [100, 0, -1]]


def test_negate_and_thresholds(tmp_path):
    m = load_map(write(tmp_path, YAML.replace("negate: 0", "negate: 1"), IMG))
    assert m.grid.tolist() == [[100, 100, 100], [0, 100, 100]]  # 205 -> p = 0.80
    m = load_map(write(tmp_path, YAML.replace("occupied_thresh: 0.65", "occupied_thresh: 0.1").replace(
        "free_thresh: 0.196", "free_thresh: 0.05"), IMG))
    assert m.grid.tolist() == [[0, 0, 0], [100, 0, 100]]


def test_scale_mode(tmp_path):
    img = np.array([[128]], dtype=np.uint8)  # p = 0.498
    m = load_map(write(tmp_path, YAML + "mode: scale\n", img))
    assert 0 < m.grid[0, 0] < 100


def test_png(tmp_path):
    import matplotlib.image as mpimg

    mpimg.imsave(tmp_path / "m.png", IMG, cmap="gray", vmin=0, vmax=255)
    m = load_map(write(tmp_path, YAML.replace("m.pgm", "m.png"), IMG, name="unused.pgm"))
    assert m.grid.tolist() == [[0, 0, 0], [100, 0, -1]]


def test_save_load_roundtrip(tmp_path):
    grid = np.array([[0, 10, 100], [-1, 70, 50]], dtype=np.int8)
    path = save_map(tmp_path / "out.yaml", GridMap(grid, 0.1, (3.0, -4.0)))
    m = load_map(path)
    assert m.origin == (3.0, -4.0) and m.resolution == 0.1
    assert m.grid.tolist() == [[0, 0, 100], [-1, 100, -1]]


def test_bad_files(tmp_path):
    with pytest.raises(MapFormatError):
        load_map(tmp_path / "missing.yaml")
    with pytest.raises(MapFormatError, match="rotated"):
        load_map(write(tmp_path, YAML.replace("0.0]", "0.5]"), IMG))
    with pytest.raises(MapFormatError, match="resolution"):
        load_map(write(tmp_path, YAML.replace("0.05", "abc"), IMG))
    (tmp_path / "bad.pgm").write_bytes(b"P6\n1 1\n255\n\x00\x00\x00")
    with pytest.raises(MapFormatError):
        load_map(write(tmp_path, YAML.replace("m.pgm", "bad.pgm"), IMG))
    with pytest.raises(MapFormatError):
        parse_map_yaml("just text without colon")
