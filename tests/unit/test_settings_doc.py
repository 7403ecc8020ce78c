"""docs/configuration.md's settings tables are the settings classes, and every service has one."""

from __future__ import annotations

import importlib

from zenav.deploy import settingsdoc
from zenav.deploy.registry import SERVICES


def test_the_settings_tables_in_the_docs_are_generated_from_the_dataclasses():
    _, stale = settingsdoc.render(settingsdoc.DOC.read_text())
    assert not stale, f"stale settings tables: {stale} (python -m zenav.deploy.settingsdoc --write)"


def test_each_service_loads_the_settings_class_its_registry_entry_documents():
    classes = settingsdoc.settings_classes()
    for name, e in SERVICES.items():
        svc = getattr(importlib.import_module(e.module), e.attr)
        if svc.settings_class is None:
            assert name not in classes, name
            continue
        assert classes[name][1] is svc.settings_class, name
