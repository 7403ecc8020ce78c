"""The local planner's settings (``[services.local_planner]``), each with its one default.

The core's part is :class:`~.planner.LocalPlannerConfig` with its sub-tables ``vfh``
(:class:`~.vfh.VfhConfig`), ``follower`` (:class:`~.follower.FollowerConfig`) and ``policy``
(:class:`~.policy.PolicyConfig`), which stay in their core modules; :class:`LocalPlannerSettings`
adds the shell's own keys.  Imports nothing of Zenoh."""

from __future__ import annotations

from dataclasses import dataclass

from zenav.settings import setting

from .planner import LocalPlannerConfig


@dataclass(frozen=True)
class LocalPlannerSettings(LocalPlannerConfig):
    """``[services.local_planner]``: the core's configuration plus the shell's keys; the shell
    hands it to :class:`~.planner.LocalPlanner` as its config."""

    tick_hz: float = setting(10.0, "setpoints keep flowing at this rate when scans stop (and then brake)",
                             unit="Hz", gt=0)
    progress_hz: float = setting(2.0, "how often local/progress (mode, seconds without progress) goes out",
                                 unit="Hz", gt=0, le=50)
    peer: str | None = setting(None, "the host whose router token is the ground link",
                               doc_default='the other host: "ground" (on "ground": "onboard")')
