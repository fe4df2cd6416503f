# seeder — every target that needs the environment builds it first.
PY      := .venv/bin/python
VENV    := .venv/.installed
SCENES  ?= 480
WORKERS ?= 2
SEED    ?= 0
OUT     ?= data/dataset.zarr
RESULTS ?= results
REPORT  ?= reports
MODEL   ?= models/diffusion.pt
STEPS   ?=
BENCH   := .venv/bin/seeder-bench
# the paper's comparison: the floor, cuRobo-1 / -10, BIT*, the expert, and the diffusion seeder when trained
BENCH_RUNS ?= linear optimizer "optimizer --planner-arg attempts=10" bitstar expert
# diffusion configurations (planner args), run when $(MODEL) exists: the paper's IK-free seeder at three
# iteration budgets and with early stop, the goal-IK inpainting variant, and the samples alone
DIFFUSION_RUNS ?= "diffusion iters=25" "diffusion iters=50" "diffusion iters=200" "diffusion iters=50 early_stop=True" \
	"diffusion iters=50 goal_ik=True" "diffusion iters=50 goal_ik=True early_stop=True" "diffusion-only"
# torch: the CPU build where there is no CUDA driver (see shared FACTS: an unpinned torch pulls CUDA).
TORCH   := $(shell command -v nvidia-smi >/dev/null 2>&1 && echo "torch>=2.2" || echo "torch==2.13.0")

.PHONY: setup test lint perf dataset train bench bench-ntrajs report clean

setup: $(VENV)

$(VENV): pyproject.toml
	test -x $(PY) || python3 -m venv .venv
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "$(TORCH)"
	$(PY) -m pip install -q -e ".[dev,learn]"
	touch $(VENV)

test: $(VENV)
	$(PY) -m pytest tests

lint: $(VENV)
	.venv/bin/ruff check datagen render benchmark pipelines tests benchmarks scripts

perf: $(VENV)
	$(PY) -m benchmarks

dataset: $(VENV)
	.venv/bin/seeder-data run --scenes $(SCENES) --workers $(WORKERS) --seed $(SEED) --out $(OUT) \
		$(if $(OVERWRITE),--overwrite)

train: $(VENV)
	.venv/bin/seeder-data train --dataset $(OUT) --out $(MODEL) $(if $(STEPS),--steps $(STEPS))

bench: $(VENV)
	for obs in depth mesh; do \
	  for p in $(BENCH_RUNS); do \
	    $(BENCH) run --planner $$p --dataset $(OUT) --observation $$obs --out $(RESULTS)/$$obs || exit 1; \
	  done; \
	  if [ -f $(MODEL) ]; then for run in $(DIFFUSION_RUNS); do \
	    set -- $$run; name=$$1; shift; args="--planner-arg checkpoint=$(MODEL)"; \
	    for kv in "$$@"; do args="$$args --planner-arg $$kv"; done; \
	    $(BENCH) run --planner $$name $$args --dataset $(OUT) --observation $$obs --out $(RESULTS)/$$obs || exit 1; \
	  done; fi; \
	done

# the paper's n_trajs ablation (depth, 50 iterations) into $(RESULTS)/ntrajs
bench-ntrajs: $(VENV)
	for n in 1 4 12 32; do \
	  $(BENCH) run --planner diffusion --planner-arg checkpoint=$(MODEL) --planner-arg n_trajs=$$n \
	    --dataset $(OUT) --observation depth --out $(RESULTS)/ntrajs || exit 1; \
	done

report: $(VENV)
	$(BENCH) report $(RESULTS)/depth $(RESULTS)/mesh $(wildcard $(RESULTS)/ntrajs) --out $(REPORT) --overwrite

clean:
	rm -rf .venv .pytest_cache
