# One venv for the whole repository. `make serve` runs the main job, `make test` the tests.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
PIP := $(BIN)/python -m pip --disable-pip-version-check
export MUJOCO_GL ?= egl

SERVE_STAMP := $(VENV)/.serve-installed
DEV_STAMP := $(VENV)/.dev-installed
PACKAGES := client/pyproject.toml server/pyproject.toml sim_clients/pyproject.toml benchmarks/pyproject.toml

.PHONY: serve test test-slow lint proto clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

# The server alone: the thin client and the server package (no simulator, no dev tools).
$(SERVE_STAMP): $(BIN)/python constraints.txt client/pyproject.toml server/pyproject.toml
	$(PIP) install -c constraints.txt torch
	$(PIP) install -c constraints.txt "./client[grpc]" ./server
	touch $@

# Everything, editable, with the test and lint tools.
$(DEV_STAMP): $(BIN)/python constraints.txt requirements-dev.txt $(PACKAGES)
	bash scripts/system-deps.sh
	$(PIP) install -c constraints.txt torch
	$(PIP) install -c constraints.txt -r requirements-dev.txt \
		-e "./client[grpc]" -e ./server -e ./sim_clients -e ./benchmarks
	touch $(DEV_STAMP) $(SERVE_STAMP)

serve: $(SERVE_STAMP)
	$(BIN)/taskanchor serve

lint: $(DEV_STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/hadolint Dockerfile

test: lint
	$(BIN)/python -m pytest -m "not slow"

test-slow: $(DEV_STAMP)
	$(BIN)/python -m pytest -m slow

proto: $(DEV_STAMP)
	bash scripts/gen-proto.sh $(BIN)/python

clean:
	rm -rf $(VENV)
