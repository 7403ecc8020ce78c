"""Declared service interfaces (zenav/interface.py): the ports, their wiring by the service base,
and their agreement with the key table; shells make no bus entity of their own."""

from __future__ import annotations

import ast
import inspect
import logging
from dataclasses import dataclass
from typing import Any

import pytest

from zenav import config as zconfig
from zenav import interface as zif
from zenav import keys as zkeys
from zenav import messages as msg
from zenav.deploy import docgen
from zenav.interface import LinkTo, Publishes, Queries, Serves, Subscribes, Watches
from zenav.service import Service
from zenav.settings import setting
from zenav.testing import REPO

# ----------------------------------------------------------------------------- the ports


def test_a_port_resolves_its_key_for_one_vehicle_or_every_vehicle():
    k = zkeys.Keys("uav7")
    assert Publishes("scan", msg.Scan).expr(k) == "zenav/uav7/lidar/scan"
    assert Subscribes("everything", vehicles="all").expr(k) == "zenav/*/**"
    assert Watches("health_all", vehicles="all").expr(k) == zkeys.all_vehicles_health()
    assert Watches("health_all", service="local_planner").expr(k) == "zenav/uav7/health/local_planner"
    assert Publishes("scan", msg.Scan).suffix() == "lidar/scan"
    assert LinkTo().key == "health_all" and LinkTo().types == (msg.Health,)


def test_a_port_refuses_a_key_that_is_not_a_keys_property_and_an_unknown_field():
    with pytest.raises(ValueError, match="not a zenav.keys.Keys property"):
        Publishes("lidar/scan", msg.Scan)
    with pytest.raises(TypeError, match="unknown field"):
        Subscribes("scan", msg.Scan, handlr="on_scan")
    with pytest.raises(ValueError, match="vehicles"):
        Subscribes("scan", msg.Scan, vehicles="some")


@dataclass(frozen=True)
class _Settings:
    level: bool = setting(False, "levelling")
    peer: str = setting("ground", "the peer")


def test_a_condition_wires_the_port_only_for_that_setting_value():
    p = Subscribes("fc_state", msg.VehicleState, handler="on_state", when=("level", True))
    assert p.active(_Settings(level=True)) and not p.active(_Settings(level=False))
    assert p.condition() == "when level = true"
    assert "when level = true" in zif.rows([p])[0][3]


# ----------------------------------------------------------------------------- wiring


class FakeBus:
    """Records what the base class declares (no Zenoh)."""

    def __init__(self) -> None:
        self.calls: list[tuple[Any, ...]] = []
        self.counters: dict[str, int] = {}

    def publisher(self, key, t, *, bulk=False, cache=0):
        self.calls.append(("pub", key, t, bulk, cache))
        return ("publisher", key)

    def subscribe(self, key, types, cb, *, name=None, recover=False):
        self.calls.append(("sub", key, tuple(types), cb.__name__, name, recover))

    def queryable(self, key, types, handler, *, name="query", workers=1):
        self.calls.append(("serve", key, types, handler.__name__, name, workers))

    def watch_alive(self, key, cb, history=True):
        self.calls.append(("watch", key, cb.__name__))

    def subscribe_order(self) -> list[str]:
        return [c[0] for c in self.calls]


class Toy(Service):
    name = "toy"
    settings_class = _Settings
    interface = (
        Publishes("scan", msg.Scan, attr="scan_pub", bulk=True),
        Publishes("fc_state", msg.VehicleState, attr="state_pub", cache=10),
        Subscribes("fc_state", msg.VehicleState, handler="on_state", when=("level", True)),
        Subscribes("path", msg.Path, handler="on_path", recover=True),
        Serves("fc_command", msg.Command, handler="on_command", workers=3),
        Watches("health_all", handler="on_planner_alive", service="local_planner"),
        Publishes("goal", msg.Goal, attr="goal_pub", per_vehicle=True),
        Queries("map_grid"),
        Subscribes("everything", wired_by="somebody else"),
    )

    def configure(self) -> None:
        # the publishers exist already; nothing is subscribed yet
        self.seen_in_configure = (self.scan_pub, self.bus.subscribe_order())

    def on_state(self, s, k): ...
    def on_path(self, p, k): ...
    def on_command(self, c): ...
    def on_planner_alive(self, k, alive): ...


def _toy(tmp_path, level: bool) -> Toy:
    cfg = zconfig.load(overrides=[f"services.toy.level={'true' if level else 'false'}"])
    return Toy(cfg, FakeBus(), logging.getLogger("toy"))


@pytest.mark.parametrize("level", [True, False])
def test_the_base_wires_publishers_before_configure_and_inputs_after(tmp_path, level):
    svc = _toy(tmp_path, level)
    svc.wire_outputs()
    svc.configure()
    svc.wire_inputs()
    bus: FakeBus = svc.bus
    assert svc.seen_in_configure == (("publisher", "zenav/uav1/lidar/scan"), ["pub", "pub"])
    assert bus.calls[:2] == [("pub", "zenav/uav1/lidar/scan", msg.Scan, True, 0),
                             ("pub", "zenav/uav1/fc/state", msg.VehicleState, False, 10)]
    inputs = bus.calls[2:]
    expected = ([("sub", "zenav/uav1/fc/state", (msg.VehicleState,), "on_state", None, False)] if level else []) + [
        ("sub", "zenav/uav1/path/global", (msg.Path,), "on_path", None, True),
        ("serve", "zenav/uav1/fc/command", (msg.Command,), "on_command", "query", 3),
        ("watch", "zenav/uav1/health/local_planner", "on_planner_alive"),
    ]
    assert inputs == expected            # per-vehicle, query-only and wired_by ports: not wired
    assert not hasattr(svc, "goal_pub")
    assert svc.publisher_for("goal_pub", "uav9") == ("publisher", "zenav/uav9/mission/goal")


# ----------------------------------------------------------------------------- the real services

INTERFACES = docgen.interfaces()
CLASSES = docgen.service_classes()


def test_every_port_of_every_service_names_a_handler_it_has_and_a_type_its_key_carries():
    for svc, ports in INTERFACES.items():
        cls = CLASSES[svc]
        attrs = [p.attr for p in ports if isinstance(p, Publishes)]
        assert len(attrs) == len(set(attrs)), f"{svc}: two publishers in one attribute"
        for p in ports:
            handler = getattr(p, "handler", "")
            if handler:
                assert callable(getattr(cls, handler, None)), f"{svc}: {p.kind} {p.key}: no method {handler}"
            if isinstance(p, Publishes):
                assert p.attr, f"{svc}: publisher {p.key} without an attribute"
                assert len(p.types) == 1, f"{svc}: publisher {p.key} must have one message type"
            if p.kind in ("sub", "serve", "watch") and not p.wired_by:
                assert handler, f"{svc}: {p.kind} {p.key} without a handler"
            if p.suffix() == "**" or p.kind in ("link", "watch"):
                continue
            info = zkeys.info(p.expr(zkeys.Keys()))
            assert set(p.types) <= set(info.types), f"{svc}: {p.key} declares {p.types}, the key carries {info.types}"
            if p.when is not None:
                field = p.when[0]
                assert field in cls.settings_class.__dataclass_fields__, f"{svc}: condition on unknown setting {field}"


def test_the_key_tables_producers_are_the_services_that_declare_publishing_them():
    prod = zif.producers(INTERFACES)
    for k in zkeys.TABLE:
        if k.suffix == "health/*":
            assert set(prod[k.suffix]) == set(INTERFACES), "every service heartbeats (the base class)"
            continue
        assert prod[k.suffix] == [k.producer], f"{k.suffix}: table says {k.producer}, interfaces say {prod[k.suffix]}"


def _bus_calls(src: str) -> list[str]:
    """``self.bus.publisher(...)``-like calls in a shell's source (the base wires those)."""
    out = []
    for n in ast.walk(ast.parse(src)):
        if (isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute)
                and n.func.attr in ("publisher", "subscribe", "queryable", "watch_alive", "token")
                and isinstance(n.func.value, ast.Attribute) and n.func.value.attr == "bus"):
            out.append(f"{n.func.attr} (line {n.lineno})")
    return out


def test_no_service_shell_declares_a_bus_entity_outside_its_interface():
    offenders = {svc: calls for svc, cls in CLASSES.items()
                 if (calls := _bus_calls(inspect.getsource(inspect.getmodule(cls))))}
    assert not offenders, f"declare these in the class's interface instead: {offenders}"


def test_the_bus_call_finder_sees_a_hand_made_subscription():
    code = ("class S:\n    def configure(self):\n        self.bus.subscribe(self.keys.scan, None, self.on)\n"
            "        self.pub = self.bus.publisher(self.keys.scan, None)\n        self.bus.session.get(1)\n")
    assert _bus_calls(code) == ["subscribe (line 3)", "publisher (line 4)"]


def test_the_architecture_docs_list_the_generated_key_table_and_interfaces():
    stale = [s for s in docgen.check() if s.startswith("architecture.md")]
    assert not stale, f"stale: {stale} (python -m zenav.deploy.docgen --write)"
    doc = (REPO / "docs" / "architecture.md").read_text()
    for svc in INTERFACES:
        assert f"| {svc} | " in doc
