# Every target bootstraps .venv when needed (idempotent: a stamp file per extra set).
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(VENV)/bin/pip
HOST   ?= 127.0.0.1

.PHONY: serve test train export bench accuracy proto clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip

# runtime only: what the server needs (no torch)
$(VENV)/.runtime: pyproject.toml | $(PY)
	$(PIP) install -q -e .
	touch $@

# everything: runtime + training + test tools
$(VENV)/.all: pyproject.toml | $(PY)
	$(PIP) install -q -e '.[train,dev]'
	touch $@ $(VENV)/.runtime

serve: $(VENV)/.runtime
	$(PY) -m server --host $(HOST)

test: $(VENV)/.all
	$(PY) -m pytest -q

train: $(VENV)/.all
	$(PY) -m interact.cli train configs/default.toml --out runs/default

bench: $(VENV)/.all
	$(PY) benchmarks/model_latency.py --out benchmarks/results/model_latency.md

accuracy: $(VENV)/.all
	$(PY) -m interact.cli accuracy --out benchmarks/results

proto: $(VENV)/.all
	$(PY) -m server.grpc.generate

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
