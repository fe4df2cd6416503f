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
# the paper's comparison, one entry per run (its diffusion entries run when $(MODEL) exists)
RUNS    ?= runs/paper.yaml
# torch: the CPU build where there is no CUDA driver (unpinned, pip pulls the multi-GB CUDA build; docs/diffusion.md)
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
	.venv/bin/ruff check datagen render diffusion benchmark pipelines tests perf scripts

perf: $(VENV)
	$(PY) -m perf

dataset: $(VENV)
	.venv/bin/seeder-data run --scenes $(SCENES) --workers $(WORKERS) --seed $(SEED) --out $(OUT) \
		$(if $(OVERWRITE),--overwrite)

train: $(VENV)
	.venv/bin/seeder-data train --dataset $(OUT) --out $(MODEL) $(if $(STEPS),--steps $(STEPS)) $(if $(EPOCHS),--epochs $(EPOCHS))

bench: $(VENV)
	$(BENCH) run-all --runs $(RUNS) --dataset $(OUT) --observation depth --out $(RESULTS)/depth --checkpoint $(MODEL)
	$(BENCH) run-all --runs $(RUNS) --dataset $(OUT) --observation mesh --out $(RESULTS)/mesh --checkpoint $(MODEL)

# the paper's n_trajs ablation (depth, 50 iterations) into $(RESULTS)/ntrajs
bench-ntrajs: $(VENV)
	$(BENCH) run-all --runs runs/ntrajs.yaml --dataset $(OUT) --observation depth --out $(RESULTS)/ntrajs --checkpoint $(MODEL)

report: $(VENV)
	$(BENCH) report $(RESULTS)/depth $(RESULTS)/mesh $(wildcard $(RESULTS)/ntrajs) --out $(REPORT) --overwrite

clean:
	rm -rf .venv .pytest_cache
