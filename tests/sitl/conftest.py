"""The SITL tests: real ArduCopter firmware (SITL) flying zenav's worlds.

They are collected only when named on the command line (``pytest tests/sitl``, as ``make
test-sitl`` runs them), so ``make test`` stays self-contained.  They take the SITL binary from
the environment variable ``ZENAV_SITL`` and fail, not skip, without it: the target that runs
them promises a SITL.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
ENV = "ZENAV_SITL"


def _asked_for(config: pytest.Config) -> bool:
    base = Path(config.invocation_params.dir)
    for arg in config.args:
        p = (base / arg.split("::", 1)[0]).resolve()
        if p == HERE or HERE in p.parents:
            return True
    return False


def pytest_ignore_collect(collection_path: Path, config: pytest.Config) -> bool | None:
    if collection_path.parent == HERE and not _asked_for(config):
        return True
    return None


@pytest.fixture(scope="session")
def sitl_binary() -> str:
    """The ArduCopter SITL binary (``ZENAV_SITL``): ``make test-sitl SITL=PATH`` sets it."""
    path = os.environ.get(ENV, "")
    if not path:
        pytest.fail(f"{ENV} is not set: run `make test-sitl SITL=path/to/arducopter` (an ArduCopter SITL build: "
                    "./waf configure --board sitl && ./waf copter in an ArduPilot tree)")
    p = Path(path).expanduser().resolve()
    if not (p.is_file() and os.access(p, os.X_OK)):
        pytest.fail(f"{ENV}={path!r} is not an executable file")
    return str(p)
