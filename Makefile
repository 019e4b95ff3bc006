# The two commands: `make run` (the main job) and `make test` (the default test suite); `make lint`: ruff.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: run test lint test-slow bench expert clean-venv

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	$(BIN)/pip install -e '.[dev]'
	touch $(STAMP)

# ARGS: extra flags, e.g. make run ARGS="--resume runs/haco" to continue an interrupted run.
run: $(STAMP)
	$(BIN)/haco train $(ARGS)

# One pytest-xdist worker per core (at most 4), whole files per worker: XLA compiles and the
# simulator run on one core each, so a serial run leaves the second core mostly idle.
test: $(STAMP)
	SDL_VIDEODRIVER=offscreen SDL_AUDIODRIVER=dummy JAX_PLATFORMS=cpu $(BIN)/python -m pytest -n auto --maxprocesses 4 --dist loadfile

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

test-slow: $(STAMP)
	SDL_VIDEODRIVER=offscreen SDL_AUDIODRIVER=dummy JAX_PLATFORMS=cpu $(BIN)/python -m pytest -m slow

bench: $(STAMP)
	JAX_PLATFORMS=cpu $(BIN)/python bench/update_throughput.py
	SDL_VIDEODRIVER=offscreen JAX_PLATFORMS=cpu $(BIN)/python bench/train_speed.py
	SDL_VIDEODRIVER=offscreen $(BIN)/python bench/env_speed.py

expert: $(STAMP)
	SDL_VIDEODRIVER=offscreen $(BIN)/python experiments/check_expert.py

clean-venv:
	rm -rf $(VENV)
