# The two commands a new user runs (README): `make simulate` and `make test`.
# Everything installs into .venv; system libraries open3d needs are installed when missing.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
SCENARIO ?= config/scenarios/water_channel.yaml
OUT    ?= out/simulate

.PHONY: setup test test-fast test-parallel lint simulate bench plan clean

setup: $(STAMP)

$(STAMP): pyproject.toml scripts/install-system-deps.sh
	bash scripts/install-system-deps.sh
	@$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 10), "Python >= 3.10 is needed, found " + sys.version.split()[0]'
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev,campaign]'
	touch $(STAMP)

# `make test`: lint, then both tiers; `make test-fast`: the unit tier alone (no processes, no flights).
test: lint
	$(BIN)/python -m pytest

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

# both tiers on two workers (pytest-xdist): the system tests one after the other on one of them
# (tests/conftest.py), the unit tier and the compute-only slow tests on the other
test-parallel: lint
	$(BIN)/python -m pytest -n 2 --dist loadgroup

lint: $(STAMP)
	$(BIN)/python -m ruff check .

simulate: $(STAMP)
	$(BIN)/mission simulate $(SCENARIO) --robot1 config/robot1.yaml --robot2 config/robot2.yaml --ground config/ground.yaml --out $(OUT)

plan: $(STAMP)
	$(BIN)/mission plan $(SCENARIO) -o $(OUT)/plan.json --plots $(OUT)

bench: $(STAMP)
	@for b in bench/*.py; do echo "== $$b"; OMP_NUM_THREADS=1 $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) out .pytest_cache
