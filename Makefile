# seeder — every target that needs the environment builds it first.
PY      := .venv/bin/python
VENV    := .venv/.installed
SCENES  ?= 160
WORKERS ?= 2
SEED    ?= 0
OUT     ?= data/dataset.zarr
# torch: the CPU build where there is no CUDA driver (see shared FACTS: an unpinned torch pulls CUDA).
TORCH   := $(shell command -v nvidia-smi >/dev/null 2>&1 && echo "torch>=2.2" || echo "torch==2.13.0")

.PHONY: setup test lint perf dataset train bench report clean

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

clean:
	rm -rf .venv .pytest_cache
