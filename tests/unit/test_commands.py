"""zenav.commands: a command whose reply the link lost is sent again when repeating it is safe."""

from __future__ import annotations

from zenav import commands
from zenav import messages as m


class FakeBus:
    """Answers the n-th query with replies[n] (an empty list: the reply was lost)."""

    def __init__(self, replies: list[list[m.CommandReply]]):
        self.replies, self.sent = replies, []

    def query(self, key, cmd, types, timeout_s):
        self.sent.append((key, cmd.action, timeout_s))
        return self.replies[len(self.sent) - 1] if len(self.sent) <= len(self.replies) else []


def test_a_lost_reply_to_a_repeatable_command_is_sent_again_until_it_comes():
    ok = m.CommandReply(action="land", success=True, reason="landing")
    bus = FakeBus([[], [], [ok]])
    reply, attempts = commands.send(bus, "k", m.Command(action="land", timeout_s=5.0))
    assert reply == ok and attempts == 3
    assert all(t <= 5.0 + commands.REPLY_MARGIN_S for _, _, t in bus.sent)


def test_takeoff_and_arm_are_sent_once():
    for action, kw in (("takeoff", {"altitude": 2.0}), ("arm", {})):
        bus = FakeBus([])
        reply, attempts = commands.send(bus, "k", m.Command(action=action, timeout_s=5.0, **kw))
        assert reply is None and attempts == 1 and len(bus.sent) == 1


def test_retries_end_with_the_callers_time():
    t = [0.0]

    class SlowBus(FakeBus):
        def query(self, key, cmd, types, timeout_s):
            t[0] += 1.0                       # each lost attempt takes a second
            return super().query(key, cmd, types, timeout_s)

    bus = SlowBus([])
    reply, attempts = commands.send(bus, "k", m.Command(action="hold", timeout_s=3.0), wait_s=4.0,
                                    clock=lambda: t[0])
    assert reply is None and 2 <= attempts <= 4
