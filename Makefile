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
		-e "./client[grpc]" -e "./server[redis]" -e ./sim_clients -e ./benchmarks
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

# ---- reproducing the shipped default policy and the suite results (benchmarks/results/) ----
DEMOS ?= data/demos
RUNS ?= runs
EVAL_EPISODES ?= 50

.PHONY: demos default-policy suite

demos: $(DEV_STAMP)
	$(BIN)/taskanchor-sim record --task all --episodes 150 --seed-start 0 --out $(DEMOS) --workers 2

# Stage 1 alone (the reactive VLA with the visual skip), then stage 2 of TaskAnchor with the
# twins' loss and 3,000 updates: the server's default since session 22.
default-policy: $(DEV_STAMP)
	$(BIN)/taskanchor train --data $(DEMOS) --variant taskanchor --visual-skip --stage2-steps 0 \
		--out $(RUNS)/taskanchor-base
	$(BIN)/taskanchor train --data $(DEMOS) --variant taskanchor --pretrained $(RUNS)/taskanchor-base/stage1 \
		--twin-weight 0.3 --stage2-steps 3000 --out $(RUNS)/taskanchor
	install -m 644 $(RUNS)/taskanchor/config.json $(RUNS)/taskanchor/model.safetensors server/taskanchor/policies/default/

# The baseline and the ablations from the same stage-1 VLA with the default's stage-2 budget
# (3,000 updates; the twins' loss where the variant has a coordinate), then every variant on the eval seeds.
suite: $(DEV_STAMP)
	$(BIN)/taskanchor train --data $(DEMOS) --variant reactive --out $(RUNS)/reactive \
		--pretrained $(RUNS)/taskanchor-base/stage1 --stage2-steps 3000
	$(BIN)/taskanchor train --data $(DEMOS) --variant coord-only --out $(RUNS)/coord-only \
		--pretrained $(RUNS)/taskanchor-base/stage1 --stage2-steps 3000 --twin-weight 0.3
	$(BIN)/taskanchor train --data $(DEMOS) --variant visual-only --out $(RUNS)/visual-only \
		--pretrained $(RUNS)/taskanchor-base/stage1 --stage2-steps 3000
	for v in taskanchor reactive coord-only visual-only; do \
		$(BIN)/taskanchor evaluate --checkpoint $(RUNS)/$$v --episodes $(EVAL_EPISODES) \
			--seed-start 10000 --json $(RUNS)/eval/$$v.json || exit 1; \
	done
	$(BIN)/taskanchor-bench suite --results $(RUNS)/eval --out benchmarks/results \
		--notes benchmarks/results/suite-notes.md
	for d in expert policy; do \
		$(BIN)/taskanchor-bench intervention --checkpoint default --episodes-per-task 2 \
			--driver $$d --out benchmarks/results || exit 1; \
	done
	$(BIN)/taskanchor-bench open-loop --checkpoint default --out benchmarks/results
	$(BIN)/taskanchor-bench first-reach --checkpoint default --out benchmarks/results
