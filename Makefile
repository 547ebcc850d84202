# Two-command quick start (README): `make demo` and `make test` each set up .venv first.
PYTHON ?= python3.11
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup demo test lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	$(BIN)/pip install -e ".[dev,baselines]"
	touch $(STAMP)

setup: $(STAMP)

# The main job: the closed loop (cameras -> perception -> APRG -> planner -> arm -> ball) learning
# the serve online, with the episode log, the agent, a plot and a Meshcat recording in runs/simulate
# (the defaults of `ttdrake simulate`; README, Quick start).
demo: $(STAMP)
	$(BIN)/ttdrake simulate --out runs/simulate

test: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

bench: $(STAMP)
	$(BIN)/python benchmarks/physics_throughput.py

clean:
	rm -rf $(VENV) build *.egg-info
