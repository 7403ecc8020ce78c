"""No dead code: vulture (the dead-code finder) reports nothing beyond what
tests/vulture_whitelist.py lists, each entry with the reason it stays, and the handlers and
settings the services' declared interfaces name as strings (the base class calls those)."""

from __future__ import annotations

import subprocess
import sys

from zenav.deploy import docgen
from zenav.testing import REPO


def interface_names() -> list[str]:
    """Handler methods, Keys properties and condition settings named in the services' ``interface``."""
    names = set()
    for ports in docgen.interfaces().values():
        for p in ports:
            names |= {n for n in (getattr(p, "handler", ""), p.key, p.when[0] if p.when else "") if n}
    return sorted(names)


def test_the_dead_code_finder_reports_nothing_unexplained(tmp_path):
    wired = tmp_path / "interface_whitelist.py"
    wired.write_text("_ = object()\n" + "".join(f"_.{n}\n" for n in interface_names()))
    r = subprocess.run([sys.executable, "-m", "vulture", "zenav", "services", "sim", "deploy", "tests", str(wired),
                        "--min-confidence", "60"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and not r.stdout.strip(), (
        "vulture found code nothing uses: remove it, or list it with its reason in "
        f"tests/vulture_whitelist.py\n{r.stdout}{r.stderr}")
