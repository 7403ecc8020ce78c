"""``pybullet``, imported without the "pybullet build time: ..." line its C module prints.

Every sim run and every process that built a world printed it.  The line is written by C stdio
to the process's stdout at import, buffered, so stdout's file descriptor points at /dev/null
while the module loads and C's buffers are flushed before it is restored.
"""

from __future__ import annotations

import ctypes
import os
import sys


def _load():
    try:
        sys.stdout.flush()
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):       # no real stdout (captured): just import
        import pybullet
        return pybullet
    libc = ctypes.CDLL(None)
    saved = os.dup(fd)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        libc.fflush(None)
        os.dup2(devnull, fd)
        import pybullet
        libc.fflush(None)
    finally:
        os.dup2(saved, fd)
        os.close(saved)
        os.close(devnull)
    return pybullet


pb = _load()
