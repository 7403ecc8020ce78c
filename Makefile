# zenav: the two commands a user needs.  `make sim` flies the simulated mission,
# `make test` runs the whole suite.  Both create .venv from scratch when it is missing.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: sim test venv clean bench

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

venv: $(STAMP)

sim: $(STAMP)
	$(VENV)/bin/zenav sim --scenario paper-truck --out out/sim

test: $(STAMP)
	$(PY) -m pytest tests

clean:
	rm -rf $(VENV) out .pytest_cache
