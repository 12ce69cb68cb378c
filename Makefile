# One venv for the whole repository. `make serve` runs the main job, `make test` the tests.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
PIP := $(BIN)/python -m pip --disable-pip-version-check
export MUJOCO_GL ?= egl

SERVE_STAMP := $(VENV)/.serve-installed
DEV_STAMP := $(VENV)/.dev-installed
PACKAGES := client/pyproject.toml server/pyproject.toml data/pyproject.toml train/pyproject.toml \
	sim_clients/pyproject.toml benchmarks/pyproject.toml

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
		-e "./client[grpc]" -e "./server[redis]" -e ./data -e ./train \
		-e "./sim_clients[policy,rerun]" -e ./benchmarks
	touch $(DEV_STAMP) $(SERVE_STAMP)

serve: $(SERVE_STAMP)
	$(BIN)/taskanchor serve

lint: $(DEV_STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/hadolint Dockerfile

# Two workers, a test file each at a time (its module fixtures, such as a live server, stay
# with it); the tests pin torch to one thread, so two workers fill this 2-core machine.
TEST_WORKERS ?= 2

test: lint
	$(BIN)/python -m pytest -m "not slow" -n $(TEST_WORKERS) --dist loadfile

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

# The shipped default policy, by its recipe (train/taskanchor_train/recipes.py): stage 1 alone,
# then TaskAnchor's stage 2 from it.
default-policy: $(DEV_STAMP)
	$(BIN)/taskanchor-train --recipe default --data $(DEMOS) --stage2-steps 0 \
		--out $(RUNS)/taskanchor-base
	$(BIN)/taskanchor-train --recipe default --data $(DEMOS) \
		--pretrained $(RUNS)/taskanchor-base/stage1 --out $(RUNS)/taskanchor
	install -m 644 $(RUNS)/taskanchor/config.json $(RUNS)/taskanchor/model.safetensors \
		server/taskanchor/checkpoints/default/

# The one-task gate's pilot (docs/experiments.md): LiftThreeTimes' clean, DART-noised and
# blind-lift demonstrations; stage 1 on the first two, stage 2 on the clean and the blind-lift
# ones; then the milestone counter (docs/method.md section 2), fitted on those and on 150 of the
# policy's own episodes under the true coordinate; installed as the shipped `lift-three-times`;
# then 50 held-out seeds (the selection range is 30000-30049, the suite's 10000-10049, the
# policy's own episodes 20000-20149).
GATE ?= runs/gate
GATE_SEEDS ?= 70000
GATE_RECORD = $(BIN)/taskanchor-sim record --task LiftThreeTimes --episodes 150 \
	--proprioception pose+motion

.PHONY: gate-demos gate

gate-demos: $(DEV_STAMP)
	$(GATE_RECORD) --workers 2 --seed-start 0 --out $(GATE)/demos
	$(GATE_RECORD) --workers 2 --seed-start 150 --action-noise 0.01 --out $(GATE)/dart
	$(GATE_RECORD) --workers 2 --seed-start 300 --misses 0.5 --out $(GATE)/misses

gate: $(DEV_STAMP)
	$(BIN)/taskanchor-train --recipe one-task --data $(GATE)/demos --data $(GATE)/dart \
		--stage2-steps 0 --out $(GATE)/base --threads 2
	$(BIN)/taskanchor-train --recipe one-task --data $(GATE)/demos --data $(GATE)/misses \
		--pretrained $(GATE)/base/stage1 --out $(GATE)/taskanchor --threads 2
	$(GATE_RECORD) --driver policy --checkpoint $(GATE)/taskanchor --coordinate truth \
		--seed-start 20000 --workers 2 --threads 2 --out $(GATE)/truth
	$(BIN)/taskanchor-train --recipe one-task --counter-from $(GATE)/taskanchor \
		--data $(GATE)/demos --data $(GATE)/misses --data $(GATE)/truth --out $(GATE)/counted \
		--threads 2
	install -m 644 -D -t server/taskanchor/checkpoints/lift-three-times \
		$(GATE)/counted/config.json $(GATE)/counted/model.safetensors
	$(BIN)/taskanchor-sim eval --checkpoint $(GATE)/counted --task LiftThreeTimes \
		--episodes 50 --seed-start $(GATE_SEEDS) --threads 2 --out $(GATE)/eval

# The baseline and the ablations by their recipes, each a stage 2 from the default's stage 1, then
# every variant in-process on the evaluation seeds, the suite page and the diagnostics.
SUITE_VARIANTS := reactive coord-only visual-only

suite: $(DEV_STAMP)
	for v in $(SUITE_VARIANTS); do \
		$(BIN)/taskanchor-train --recipe $$v --data $(DEMOS) \
			--pretrained $(RUNS)/taskanchor-base/stage1 --out $(RUNS)/$$v || exit 1; \
	done
	for v in taskanchor $(SUITE_VARIANTS); do \
		$(BIN)/taskanchor-sim eval --checkpoint $(RUNS)/$$v --episodes $(EVAL_EPISODES) \
			--seed-start 10000 --video-episodes 0 --no-reference --no-plots \
			--out $(RUNS)/eval/$$v || exit 1; \
	done
	$(BIN)/taskanchor-bench suite --results $(RUNS)/eval --out benchmarks/results \
		--notes benchmarks/results/suite-notes.md
	for d in expert policy; do \
		$(BIN)/taskanchor-bench intervention --checkpoint default --episodes-per-task 2 \
			--driver $$d --out benchmarks/results || exit 1; \
	done
	$(BIN)/taskanchor-bench memory --checkpoint default --out benchmarks/results
	$(BIN)/taskanchor-bench open-loop --checkpoint default --out benchmarks/results
	$(BIN)/taskanchor-bench first-reach --checkpoint default --out benchmarks/results
