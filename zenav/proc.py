"""Child processes that cannot outlive their parent, and stopping them by process group.

Used by the supervisor, the test helpers and the network-namespace harness alike."""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess


def child_setup() -> None:
    """``preexec_fn``: the child gets its own process group (so its whole tree can be
    signalled) and PR_SET_PDEATHSIG, so it dies with its parent even after a kill -9."""
    os.setpgrp()
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def stop_group(p: subprocess.Popen, grace_s: float = 5.0) -> int | None:
    """SIGTERM the process group of ``p``, SIGKILL it after ``grace_s``; the exit status."""
    if p.poll() is not None:
        return p.returncode
    try:
        os.killpg(p.pid, signal.SIGTERM)
    except ProcessLookupError:
        return p.wait(timeout=5)
    try:
        p.wait(timeout=grace_s)
    except subprocess.TimeoutExpired:
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        p.wait(timeout=5)
    return p.returncode
