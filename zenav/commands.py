"""Sending an operator command to fc_bridge over ``fc/command``, as every client must.

A reply can be lost with the link: fc_bridge carried out the command, but the transport that
held its answer closed in a flap, and the query ends with no reply.  Or the query went out in
the instant after a reconnect, before fc_bridge's queryable was declared again, and found no
one.  As a ground station re-sends a MAVLink COMMAND_LONG that got no COMMAND_ACK, a command
that is safe to repeat is sent again until a reply comes or the caller's time is up;
``arm`` and ``takeoff`` are sent once (a second takeoff while climbing is refused, which would
hide that the first was accepted).  `zenav cmd`, the ground station and the sim mission use this.
"""

from __future__ import annotations

import time
from typing import Any

from zenav import messages as m

#: actions whose effect is the same however often fc_bridge receives them
REPEATABLE = frozenset({"land", "hold", "disarm", "goto", "resume"})
#: extra time for a reply beyond the command's own timeout (fc_bridge answers at its end)
REPLY_MARGIN_S = 2.0
#: pause before sending again: a reconnect declares fc_bridge's queryable within this
RETRY_PAUSE_S = 0.2


def send(bus: Any, key: str, cmd: m.Command, wait_s: float | None = None,
         clock: Any = time.monotonic) -> tuple[m.CommandReply | None, int]:
    """Send ``cmd`` on ``key`` and return (its reply or None, attempts made).  ``wait_s``: how
    long to wait in all (default: the command's timeout plus :data:`REPLY_MARGIN_S`)."""
    total = cmd.timeout_s + REPLY_MARGIN_S if wait_s is None else wait_s
    deadline = clock() + total
    attempts = 0
    while True:
        left = deadline - clock()
        attempts += 1
        replies = bus.query(key, cmd, m.CommandReply, timeout_s=max(0.5, left))
        if replies:
            return replies[0], attempts
        if cmd.action not in REPEATABLE or deadline - clock() < RETRY_PAUSE_S + 0.5:
            return None, attempts
        time.sleep(RETRY_PAUSE_S)
