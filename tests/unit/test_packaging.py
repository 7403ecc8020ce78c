"""The repository stands on its own: one importable package, its data inside it, no path
outside the checkout, and the system-package step that `make test` and `make sim` run first."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from zenav.testing import REPO

pytestmark = pytest.mark.timeout(300)

# what a wheel must carry besides Python modules, by installed path
DATA = ["zenav/sim/worlds/paper-truck.toml", "zenav/sim/ardupilot/zenav-quad.parm", "zenav/services/ground_station/static/index.html",
        "zenav/services/ground_station/static/app.js", "zenav/deploy/profiles/sim.toml",
        "zenav/deploy/hosts/onboard.toml", "zenav/deploy/systemd/zenav-onboard.service",
        "zenav/services/global_planner/cases/cases.json", "zenav/services/global_planner/cases/paper-like.pgm"]


def _git_files() -> list[str]:
    r = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True)
    return [f for f in r.stdout.decode().split("\0") if f]


def test_pip_install_puts_nothing_but_zenav_at_the_top_of_site_packages(tmp_path: Path) -> None:
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, src / name)
    for d in ("zenav", "services", "sim", "deploy"):
        shutil.copytree(REPO / d, src / d, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    target = tmp_path / "site"
    r = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                        "--target", str(target), str(src)], capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr
    assert "deprecated" not in r.stderr.lower(), r.stderr
    top = sorted(p.name for p in target.iterdir())
    assert [t for t in top if not t.startswith("zenav-") and t != "bin"] == ["zenav"], top
    missing = [f for f in DATA if not (target / f).is_file()]
    assert not missing, missing
    # every package folder of the repository is in the wheel
    for d in ("services", "sim", "deploy"):
        for init in (REPO / d).rglob("__init__.py"):
            rel = init.relative_to(REPO)
            assert (target / "zenav" / rel).is_file(), rel
    # the installed copy imports and finds its data from anywhere, without the checkout
    probe = ("import zenav.sim.world as w, zenav.deploy.registry as r, zenav.services.ground_station.server as s;"
             "print(w.__file__); print(r.__file__)")
    env = {**os.environ, "PYTHONPATH": str(target)}
    out = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, env=env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert all(line.startswith(str(target)) for line in out.stdout.split()), out.stdout


def test_pyproject_lists_every_package_folder() -> None:
    import tomllib
    cfg = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(cfg["packages"])
    roots = {v: k for k, v in cfg["package-dir"].items()}
    found = set()
    for root, pkg in roots.items():
        for init in (REPO / root).rglob("__init__.py"):
            rel = init.parent.relative_to(REPO / root)
            found.add(".".join([pkg, *rel.parts]))
    assert found <= listed, sorted(found - listed)


# a path on a development machine or in a folder beside the checkout
OUTSIDE = re.compile(r"\.\./shared|/work/|/home/\w|/Users/\w|ZENAV_SHARED|DESIGN\.md|notes/zenoh")


#: the one file that may name the CI machine's folder beside the checkout: CI's entry point,
#: which runs the SITL tests with the ArduCopter SITL build kept there
CI_ENTRY = ".ci/run"


def test_no_file_names_a_path_outside_the_repository() -> None:
    hits = []
    me = Path(__file__).resolve().relative_to(REPO).as_posix()
    for f in _git_files():
        p = REPO / f
        if f in (me, CI_ENTRY) or not p.is_file() or p.suffix in (".gz", ".png", ".pgm", ".mcap"):
            continue
        try:
            text = p.read_text()
        except UnicodeDecodeError:
            continue
        for n, line in enumerate(text.splitlines(), 1):
            if OUTSIDE.search(line):
                hits.append(f"{f}:{n}: {line.strip()[:100]}")
    assert not hits, "\n".join(hits)


def test_system_deps_as_a_normal_user_stops_with_the_command_to_run() -> None:
    """`make sim` / `make test` call deploy/system-deps.sh first: as root it installs what is
    missing; as anyone else it stops at once and prints the apt-get command."""
    script = REPO / "deploy/system-deps.sh"
    if os.geteuid() == 0:
        # the nobody user must be able to read the script: a checkout (or a mktemp -d above
        # it) may be private to root, so run a copy from a folder anyone can read
        shared = Path(tempfile.mkdtemp(prefix="zenav-sysdeps-"))
        shared.chmod(0o755)
        script = Path(shutil.copy(script, shared / "system-deps.sh"))
        script.chmod(0o644)
        cmd = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", "sh", str(script), "sim"]
    else:
        cmd = ["sh", str(script), "sim"]
    env = {**os.environ, "PYTHON": "/bin/false"}          # a python without venv
    try:
        r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=30)
    finally:
        if script.parent.name.startswith("zenav-sysdeps-"):
            shutil.rmtree(script.parent, ignore_errors=True)
    assert r.returncode == 1, (r.stdout, r.stderr)
    assert "missing system packages: python3-venv" in r.stderr
    assert "apt-get install -y --no-install-recommends python3-venv" in r.stderr
    # with everything present it says nothing and succeeds
    ok = subprocess.run(["sh", str(REPO / "deploy/system-deps.sh"), "sim"], capture_output=True,
                        text=True, timeout=30, env={**os.environ, "PYTHON": sys.executable})
    assert ok.returncode == 0 and ok.stdout == "" and ok.stderr == "", (ok.stdout, ok.stderr)
