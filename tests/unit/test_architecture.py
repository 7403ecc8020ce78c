"""The layering rules, checked on the source: cores import neither Zenoh nor the bus, no service
imports another service, neither services nor the simulator import the deployment tools
(deploy/), and the simulator imports no service shell.

A *shell* is a module that wires a core to the bus: each service's ``service.py``, and the few
modules listed in :data:`SHELLS` (the live recorder, the command-line tools).  Every other
module under ``services/`` and ``sim/`` is a core (benchmarks included: they drive cores)."""

from __future__ import annotations

import ast
from pathlib import Path

from zenav.testing import REPO

#: shell modules besides each service's service.py: they hold a Zenoh session by design
SHELLS = frozenset({
    "services/recorder/live.py",       # recording from a live session (recorder service, zenav record)
    "services/recorder/cli.py",        # zenav record / replay / export / plot
})
#: what only shells may import
BUS_MODULES = ("zenoh", "zenav.bus", "zenav.service", "zenav.link")


def imports(source: str) -> set[str]:
    """Every module a source imports, at any depth (function-level imports included)."""
    out: set[str] = set()
    for n in ast.walk(ast.parse(source)):
        if isinstance(n, ast.Import):
            out |= {a.name for a in n.names}
        elif isinstance(n, ast.ImportFrom) and n.module and n.level == 0:
            out.add(n.module)
            out |= {f"{n.module}.{a.name}" for a in n.names}
    return out


def violations(rel: str, source: str) -> list[str]:
    """The rules a module at repository path ``rel`` breaks."""
    parts = Path(rel).parts
    mods = imports(source)
    out = []
    shell = parts[-1] == "service.py" or rel in SHELLS
    if not shell:
        out += [f"{rel}: a core imports {m}" for m in sorted(mods)
                if any(m == b or m.startswith(b + ".") for b in BUS_MODULES)]
    if parts[0] == "services":
        own = f"zenav.services.{parts[1]}"
        out += [f"{rel}: imports another service, {m}" for m in sorted(mods)
                if m.startswith("zenav.services.") and not (m == own or m.startswith(own + "."))
                and m.count(".") >= 2]
    if parts[0] in ("services", "sim"):
        out += [f"{rel}: imports the deployment tools, {m}" for m in sorted(mods)
                if m == "zenav.deploy" or m.startswith("zenav.deploy.")]
    if parts[0] == "sim":
        out += [f"{rel}: the simulator imports a service shell, {m}" for m in sorted(mods)
                if m.startswith("zenav.services.") and (m.endswith(".service") or ".service." in m)]
    return out


def _modules() -> list[Path]:
    return sorted(list(REPO.glob("services/*/*.py")) + list(REPO.glob("sim/*.py")))


def test_the_repository_keeps_its_layers():
    found = [v for p in _modules() for v in violations(str(p.relative_to(REPO)), p.read_text())]
    assert not found, "\n".join(found)


def test_the_check_would_catch_each_kind_of_violation():
    assert violations("services/mapper/slam.py", "import zenoh\n") == \
        ["services/mapper/slam.py: a core imports zenoh"]
    assert violations("services/mapper/slam.py", "def f():\n    from zenav.bus import Bus\n") == \
        ["services/mapper/slam.py: a core imports zenav.bus", "services/mapper/slam.py: a core imports zenav.bus.Bus"]
    assert violations("services/mapper/service.py", "import zenoh\nfrom zenav.service import Service\n") == []
    assert violations("services/mapper/bench.py", "from zenav.services.lidar.carmen import read_lasers\n") == [
        "services/mapper/bench.py: imports another service, zenav.services.lidar.carmen",
        "services/mapper/bench.py: imports another service, zenav.services.lidar.carmen.read_lasers"]
    assert violations("services/mapper/slam.py", "from zenav.services.mapper import grid\n") == []
    assert violations("sim/runner.py", "from zenav.services.lidar.service import sim_device_path\n")[0] == \
        "sim/runner.py: the simulator imports a service shell, zenav.services.lidar.service"
    assert violations("sim/rplidar_emu.py", "from zenav.services.lidar import rplidar_protocol\n") == []
    assert violations("services/recorder/cli.py", "def f():\n    from zenav.deploy import cli\n") == [
        "services/recorder/cli.py: imports the deployment tools, zenav.deploy",
        "services/recorder/cli.py: imports the deployment tools, zenav.deploy.cli"]
