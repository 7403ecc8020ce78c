"""No dead code: vulture (the dead-code finder) reports nothing beyond what
tests/vulture_whitelist.py lists, each entry with the reason it stays."""

from __future__ import annotations

import subprocess
import sys

from zenav.testing import REPO


def test_the_dead_code_finder_reports_nothing_unexplained():
    r = subprocess.run([sys.executable, "-m", "vulture", "zenav", "services", "sim", "deploy", "tests",
                        "--min-confidence", "60"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and not r.stdout.strip(), (
        "vulture found code nothing uses: remove it, or list it with its reason in "
        f"tests/vulture_whitelist.py\n{r.stdout}{r.stderr}")
