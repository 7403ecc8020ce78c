"""The generated parts of the docs: settings tables, the key table and the service interfaces.

Each generated block sits between two markers:

    <!-- settings NAME: generated from MODULE:CLASS by deploy/docgen.py; do not edit -->
    ...
    <!-- end settings NAME -->

* docs/configuration.md: a ``settings NAME`` block per table of the host file
  (:data:`zenav.config.TABLES`: host, router, bus) and per service whose registry entry names
  its settings dataclass (:func:`zenav.settings.markdown`).
* docs/architecture.md: ``keys`` (the key table, :data:`zenav.keys.TABLE`, with each key's
  consumers drawn from the services' declared interfaces), ``listeners`` (who publishes and who
  consumes each key) and ``interfaces`` (each service's ports, :mod:`zenav.interface`).

``python -m zenav.deploy.docgen --write`` rewrites the blocks; without ``--write`` it lists the
stale ones and exits 1 (tests/unit/test_docgen.py runs the check).
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys
from pathlib import Path

from zenav import config as zconfig
from zenav import interface as zif
from zenav import keys as zkeys
from zenav.deploy.registry import SERVICES
from zenav.settings import markdown

DOCS = Path(__file__).resolve().parent.parent / "docs"
CONFIGURATION = DOCS / "configuration.md"
ARCHITECTURE = DOCS / "architecture.md"


def settings_classes() -> dict[str, tuple[str, type]]:
    """Service name -> (its "module:Class", the class), for every service that names one."""
    out = {}
    for name, e in SERVICES.items():
        if e.settings:
            mod, attr = e.settings.split(":")
            out[name] = (e.settings, getattr(importlib.import_module(mod), attr))
    return out


def service_classes() -> dict[str, type]:
    """Service name -> its class (imports every service module)."""
    return {name: getattr(importlib.import_module(e.module), e.attr) for name, e in SERVICES.items()}


def interfaces() -> dict[str, tuple[zif.Port, ...]]:
    """Service name -> its declared ports."""
    return {name: cls.interface for name, cls in service_classes().items()}


def key_table() -> str:
    """The key table, with a consumers column from the declared interfaces."""
    return zkeys.markdown_table(zif.consumers(interfaces()))


def listeners_table() -> str:
    """Per key: its message types, the services that publish (or serve) it and those that
    subscribe, query or watch it, with the port's notes (recover, a condition)."""
    ifs = interfaces()
    pubs: dict[str, list[str]] = {k.suffix: [] for k in zkeys.TABLE}
    subs: dict[str, list[str]] = {k.suffix: [] for k in zkeys.TABLE}
    for svc, ports in ifs.items():
        for p in ports:
            if p.suffix() == "**":
                continue                        # every key: said under the table
            note = ", ".join(n for n in (
                "recovers" if getattr(p, "recover", False) else "",
                p.condition(),
                {"query": "queries", "serve": "serves queries", "link": "link: health/router-<peer>",
                 "watch": f"watches {getattr(p, 'service', '') or 'every service'}"}.get(p.kind, "")) if n)
            label = f"{svc} ({note})" if note else svc
            for suffix in p.table_keys():
                (pubs if p.kind in ("pub", "serve") else subs)[suffix].append(label)
    pubs["health/*"] = ["every service (the base class), every router"]
    rows = ["| key | message | published by | consumed by |", "|---|---|---|---|"]
    for k in zkeys.TABLE:
        types = ", ".join(t.__name__ for t in k.types)
        rows.append(f"| `{k.suffix}` | {types} | {'; '.join(pubs[k.suffix]) or '-'} | "
                    f"{'; '.join(subs[k.suffix]) or '-'} |")
    return "\n".join(rows)


def interfaces_table() -> str:
    """Each service's ports: what ``zenav status --all`` prints under it."""
    rows = ["| service | port | key | message | notes |", "|---|---|---|---|---|"]
    for svc, ports in interfaces().items():
        for kind, key, types, notes in zif.rows(ports):
            rows.append(f"| {svc} | {kind} | `{key}` | {types} | {notes} |")
    return "\n".join(rows)


def _block(tag: str, where: str, body: str) -> str:
    return (f"<!-- {tag}: generated from {where} by deploy/docgen.py; do not edit -->\n"
            f"{body}\n<!-- end {tag} -->")


def blocks() -> dict[Path, list[tuple[str, str, str]]]:
    """Doc -> [(tag, source, body)] of every generated block."""
    conf = [(f"settings {name}", f"zenav.config:{cls.__name__}", markdown(cls))
            for name, cls in zconfig.TABLES.items() if cls is not None]
    conf += [(f"settings {name}", where, markdown(cls)) for name, (where, cls) in settings_classes().items()]
    arch = [("keys", "zenav.keys.TABLE and the services' interfaces", key_table()),
            ("listeners", "the services' interfaces", listeners_table()),
            ("interfaces", "the services' interfaces", interfaces_table())]
    return {CONFIGURATION: conf, ARCHITECTURE: arch}


def render(text: str, doc_blocks: list[tuple[str, str, str]]) -> tuple[str, list[str]]:
    """The doc with every block regenerated, and the tags whose block was stale or absent."""
    stale = []
    for tag, where, body in doc_blocks:
        pat = re.compile(rf"<!-- {re.escape(tag)}: .*?<!-- end {re.escape(tag)} -->", re.S)
        new = _block(tag, where, body)
        m = pat.search(text)
        if m is None:
            stale.append(f"{tag} (no block)")
            continue
        if m.group(0) != new:
            stale.append(tag)
            text = text[:m.start()] + new + text[m.end():]
    return text, stale


def check() -> list[str]:
    """``doc: tag`` of every stale or missing block."""
    out = []
    for doc, bl in blocks().items():
        _, stale = render(doc.read_text(), bl)
        out += [f"{doc.name}: {s}" for s in stale]
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m zenav.deploy.docgen", description=__doc__.split("\n\n")[0])
    p.add_argument("--write", action="store_true", help="rewrite the stale blocks")
    a = p.parse_args(argv)
    status = 0
    for doc, bl in blocks().items():
        text, stale = render(doc.read_text(), bl)
        missing = [s for s in stale if s.endswith("(no block)")]
        if a.write:
            if missing:
                print(f"{doc.name}: add a block for: {', '.join(missing)}", file=sys.stderr)
                status = 1
            doc.write_text(text)
            print(f"{doc}: {len(stale) - len(missing)} block(s) rewritten")
        elif stale:
            print(f"stale generated blocks in {doc}: {', '.join(stale)} (python -m zenav.deploy.docgen --write)")
            status = 1
    return status


if __name__ == "__main__":
    raise SystemExit(main())
