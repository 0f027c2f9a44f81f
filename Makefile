# Single source of truth for set-up, the main job and the tests (README and .ci/run call these).
PYTHON ?= python3.11
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: setup demo test lint format bench clean

$(STAMP): pyproject.toml constraints.txt
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "need $(PYTHON)"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -c constraints.txt -e '.[dev,ray,minigrid,bench]'
	@touch $(STAMP)

setup: $(STAMP)

## The main job: a short CraftWorld task stream end to end on the default library ./optlib.db
demo: $(STAMP)
	$(BIN)/optlib init
	$(BIN)/optlib stream experiments/demo-stream.toml --db optlib.db --out runs/demo

## The tests (what CI runs)
test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	# one test at a time to each worker, in the order tests/conftest.py gives (longest first):
	# xdist's default hands out blocks of ~150, so the long tests all landed on one worker
	$(BIN)/python -m pytest -n auto --maxschedchunk 1

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

bench: $(STAMP)
	$(BIN)/optlib bench library --json
	$(BIN)/optlib bench env --env craftworld --json

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
