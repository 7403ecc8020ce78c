"""The generated doc blocks are current: docs/configuration.md's settings tables are the settings
classes (and every service has one); docs/architecture.md's key table and interfaces are
zenav.keys.TABLE and the services' declared ports."""

from __future__ import annotations

import importlib

from zenav.deploy import docgen
from zenav.deploy.registry import SERVICES


def test_every_generated_block_in_the_docs_is_current():
    stale = docgen.check()
    assert not stale, f"stale generated blocks: {stale} (python -m zenav.deploy.docgen --write)"


def test_a_stale_or_missing_block_is_reported(tmp_path):
    (tag, where, body), *_ = docgen.blocks()[docgen.CONFIGURATION]
    good = docgen._block(tag, where, body)
    assert docgen.render(f"x\n{good}\ny", [(tag, where, body)]) == (f"x\n{good}\ny", [])
    edited = good.replace("|---", "|-- ", 1)
    assert docgen.render(edited, [(tag, where, body)]) == (good, [tag])
    assert docgen.render("nothing", [(tag, where, body)])[1] == [f"{tag} (no block)"]


def test_each_service_loads_the_settings_class_its_registry_entry_documents():
    classes = docgen.settings_classes()
    for name, e in SERVICES.items():
        svc = getattr(importlib.import_module(e.module), e.attr)
        if svc.settings_class is None:
            assert name not in classes, name
            continue
        assert classes[name][1] is svc.settings_class, name
