# Every target creates or reuses the local virtual environment .venv and installs
# the project into it (editable), so a fresh machine needs only python3, pip, make.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.diffik-installed

.PHONY: demo test lint bench install clean

install: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test,lint]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/diffik run --scene planar3 --target 3,3 --duration 3 --out out/demo

test: $(STAMP)
	$(BIN)/python -m pytest -q -n 2

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy diffik tests benchmarks

bench: $(STAMP)
	$(BIN)/diffik bench

clean:
	rm -rf $(VENV) out build *.egg-info
