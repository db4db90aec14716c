# Every target creates or reuses the local virtual environment .venv and installs
# the project into it (editable), so a fresh machine needs only python3, pip, make.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.diffik-installed

.PHONY: demo examples test lint wheel-check bench bench-quick soak install clean

install: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test,lint]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/diffik run --scene planar3 --target 3,3 --duration 3 --out out/demo

# The examples (examples/*.py), headless: videos and figures into out/examples/NAME/;
# the headline figure is copied to docs/. They use MuJoCo Menagerie robots: from
# MENAGERIE_ROOT, else ../shared/menagerie when it exists (as tests/conftest.py), else
# the loader downloads them.
EXAMPLES := humanoid_reach strict_vs_weighted dual_arm_handover arm_circle_with_limits \
	from_mink swap_solvers
LOCAL_MENAGERIE := $(wildcard $(abspath ..)/shared/menagerie)
ifneq ($(LOCAL_MENAGERIE),)
examples: export MENAGERIE_ROOT ?= $(LOCAL_MENAGERIE)
endif
examples: $(STAMP)
	@set -e; for name in $(EXAMPLES); do \
		echo "== $(BIN)/python examples/$$name.py"; $(BIN)/python examples/$$name.py; done
	cp out/examples/strict_vs_weighted/strict_vs_weighted.png docs/strict_vs_weighted.png

test: $(STAMP)
	$(BIN)/python -m pytest -q -n 2

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy diffik tests benchmarks examples

# Build the wheel, install it in a fresh venv in a temporary directory outside the
# checkout and run `diffik run --scene arm7 --json` there (needs only python3 and pip).
wheel-check:
	bash .ci/wheel-check $(PYTHON)

# The full sweep (about 5 minutes) into benchmarks/results/; rows already measured
# are skipped (diffik bench --fresh measures everything again).
bench: $(STAMP)
	$(BIN)/diffik bench
	$(BIN)/python benchmarks/seed_experiments.py

bench-quick: $(STAMP)
	$(BIN)/diffik bench --quick

# 100,000 control steps over random arms, targets, limits and every tight solver.
soak: $(STAMP)
	$(BIN)/python benchmarks/soak.py

clean:
	rm -rf $(VENV) out build *.egg-info
