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
    stop_groups([p], grace_s)
    return p.returncode


def stop_groups(procs: list[subprocess.Popen], grace_s: float = 5.0) -> None:
    """:func:`stop_group` for several processes at once: every group gets its SIGTERM first,
    then each has what is left of the one ``grace_s`` before its SIGKILL.  Stopping ten
    services this way takes as long as the slowest, not the sum."""
    import time

    live = []
    for p in procs:
        if p.poll() is not None:
            continue
        try:
            os.killpg(p.pid, signal.SIGTERM)
            live.append(p)
        except ProcessLookupError:
            p.wait(timeout=5)
    deadline = time.monotonic() + grace_s
    for p in live:
        try:
            p.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait(timeout=5)
