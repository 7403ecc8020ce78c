"""The settings tables of docs/configuration.md, generated from the services' settings classes.

Each service whose registry entry names its settings dataclass has a block in the doc between

    <!-- settings NAME: generated from MODULE:CLASS by deploy/settingsdoc.py; do not edit -->
    ...
    <!-- end settings NAME -->

``python -m zenav.deploy.settingsdoc --write`` rewrites the blocks; without ``--write`` it
lists the stale ones and exits 1 (tests/unit/test_settings_doc.py runs the check).
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys
from pathlib import Path

from zenav.deploy.registry import SERVICES
from zenav.settings import markdown

DOC = Path(__file__).resolve().parent.parent / "docs" / "configuration.md"


def settings_classes() -> dict[str, tuple[str, type]]:
    """Service name -> (its "module:Class", the class), for every service that names one."""
    out = {}
    for name, e in SERVICES.items():
        if e.settings:
            mod, attr = e.settings.split(":")
            out[name] = (e.settings, getattr(importlib.import_module(mod), attr))
    return out


def _block(name: str, where: str, cls: type) -> str:
    return (f"<!-- settings {name}: generated from {where} by deploy/settingsdoc.py; do not edit -->\n"
            f"{markdown(cls)}\n<!-- end settings {name} -->")


def render(text: str) -> tuple[str, list[str]]:
    """The doc with every block regenerated, and the names whose block was stale or absent."""
    stale = []
    for name, (where, cls) in settings_classes().items():
        pat = re.compile(rf"<!-- settings {re.escape(name)}: .*?<!-- end settings {re.escape(name)} -->", re.S)
        new = _block(name, where, cls)
        m = pat.search(text)
        if m is None:
            stale.append(f"{name} (no block)")
            continue
        if m.group(0) != new:
            stale.append(name)
            text = text[:m.start()] + new + text[m.end():]
    return text, stale


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m zenav.deploy.settingsdoc", description=__doc__.split("\n\n")[0])
    p.add_argument("--write", action="store_true", help="rewrite the stale blocks")
    a = p.parse_args(argv)
    text, stale = render(DOC.read_text())
    if a.write:
        missing = [s for s in stale if s.endswith("(no block)")]
        if missing:
            print(f"add a block for: {', '.join(missing)}", file=sys.stderr)
        DOC.write_text(text)
        print(f"{DOC}: {len(stale) - len(missing)} block(s) rewritten")
        return 1 if missing else 0
    if stale:
        print(f"stale settings tables in {DOC}: {', '.join(stale)} (python -m zenav.deploy.settingsdoc --write)")
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
