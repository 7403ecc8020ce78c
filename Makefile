# zenav: the two commands a user needs.  `make sim` flies the simulated mission,
# `make test` lints and runs the whole suite.  Both set up what they need on a fresh Debian
# machine: the system packages first (deploy/system-deps.sh: installed when run as root,
# otherwise the exact apt-get command is printed), then .venv from PyPI when it is missing
# or older than pyproject.toml.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

KERNELS_STAMP := $(VENV)/.kernels
KERNEL_SRC := $(wildcard services/global_planner/*.py services/mapper/*.py)

.PHONY: sim test test-sitl venv clean system-deps-sim system-deps-test bytecode kernels
# the system packages must be there before the venv is built
.NOTPARALLEL:

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

system-deps-sim:
	@PYTHON=$(PYTHON) sh deploy/system-deps.sh sim

system-deps-test:
	@PYTHON=$(PYTHON) sh deploy/system-deps.sh test

venv: system-deps-sim $(STAMP)

# Byte-compile what changed: where PYTHONDONTWRITEBYTECODE is set, every service start (and
# every restart after a crash) would otherwise compile zenav's sources again.
bytecode: $(STAMP)
	@$(PY) -m compileall -q zenav services sim deploy

# Compile the global planner's and the mapper's numba kernels into numba's cache (their
# __pycache__) once per checkout: cold, it takes 20-60 s, which the first planner process would
# otherwise spend before it answers its first goal, and every test and mapper process before the
# cache is written.
$(KERNELS_STAMP): $(STAMP) $(KERNEL_SRC)
	@echo "compiling the planner and mapper kernels (once per checkout, up to a minute or two)"
	@$(PY) -c 'from zenav.services.global_planner.planners import warm_up; warm_up()'
	@$(PY) -c 'from zenav.services.mapper.backend import warm_up; warm_up()'
	@touch $(KERNELS_STAMP)

kernels: $(KERNELS_STAMP)

sim: system-deps-sim $(STAMP) bytecode kernels
	$(VENV)/bin/zenav sim --scenario paper-truck --out out/sim

# The unit tests (pure: no processes, ports or files in common) run on two workers; the
# integration, chaos and browser tests start real processes and routers and stay serial.
test: system-deps-test $(STAMP) bytecode kernels
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -n 2 tests/unit
	$(PY) -m pytest tests --ignore=tests/unit

# `make test-sitl SITL=path/to/arducopter`: real ArduCopter firmware (SITL) flying zenav's worlds
# (tests/sitl: the lockstep physics, the emulated autopilot's conformance with SITL, the seed's
# missions).  Not part of `make test`, which needs nothing outside the checkout.  Build a SITL
# with ./waf configure --board sitl && ./waf copter in an ArduPilot tree.
test-sitl: system-deps-sim $(STAMP) bytecode kernels
	@test -n "$(SITL)" || { echo "make test-sitl: name the ArduCopter SITL binary: make test-sitl SITL=path/to/arducopter" >&2; exit 2; }
	ZENAV_SITL="$(abspath $(SITL))" $(PY) -m pytest tests/sitl

clean:
	rm -rf $(VENV) out .pytest_cache
