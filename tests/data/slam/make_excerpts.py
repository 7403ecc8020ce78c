"""Cut the suite's excerpts from the full CARMEN logs of the Freiburg SLAM benchmark.

    python tests/data/slam/make_excerpts.py DIR

DIR holds ``mit-csail.clf``, ``aces.clf`` and ``fr-clinic.clf`` with their ``.relations``.
Each excerpt keeps the log's header comments and its first N laser lines (with the ODOM
lines between them), gzip-compressed, and the relations whose two scans both fall inside
it.  The files are written next to this script; README.md beside it says what they are.
"""

from __future__ import annotations

import gzip
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
# log -> laser lines kept.  Enough for the suite: the lidar replay and the mapper service
# tests, the readers of all three line formats, a SLAM bench run with real relations.
EXCERPTS = {"mit-csail": 600, "aces": 500, "fr-clinic": 400}
LASER = ("FLASER", "ROBOTLASER1")


def _ipc_stamp(line: str) -> float:
    return float(line.split()[-3])


def cut(src_dir: Path, name: str, n: int) -> tuple[int, int]:
    kept: list[str] = []
    stamps: list[float] = []
    with open(src_dir / f"{name}.clf", encoding="ascii", errors="replace") as fh:
        for line in fh:
            if line.startswith("#") or not line.strip():
                if not stamps:
                    kept.append(line)
                continue
            kind = line.split(None, 1)[0]
            if kind in LASER:
                if len(stamps) == n:
                    break
                stamps.append(_ipc_stamp(line))
                kept.append(line)
            elif kind == "ODOM" and stamps:
                kept.append(line)
    # mtime=0: the same input gives the same bytes, so a re-cut shows no diff
    with open(HERE / f"{name}-{n}.clf.gz", "wb") as raw, \
            gzip.GzipFile(fileobj=raw, mode="wb", compresslevel=9, mtime=0) as out:
        out.write("".join(kept).encode("ascii"))
    have = sorted(stamps)
    lo, hi = have[0] - 1e-3, have[-1] + 1e-3
    rels = []
    for line in (src_dir / f"{name}.relations").read_text().splitlines():
        f = line.split()
        if len(f) >= 8 and not line.startswith("#") and lo <= float(f[0]) <= hi and lo <= float(f[1]) <= hi:
            rels.append(line)
    (HERE / f"{name}-{n}.relations").write_text("\n".join(rels) + "\n")
    return len(stamps), len(rels)


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    for name, n in EXCERPTS.items():
        scans, rels = cut(Path(argv[0]), name, n)
        print(f"{name}: {scans} scans, {rels} relations")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
