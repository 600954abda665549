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

# the bundled models: train both variants, evaluate them, export them with their cards
train: $(VENV)/.all
	$(PY) -m interact.cli train configs/default.toml --quiet --out runs/default
	$(PY) -m interact.cli train configs/default.toml --quiet --variant marginal --out runs/default-marginal
	$(MAKE) export

export: $(VENV)/.all
	$(PY) -m interact.cli evaluate --config configs/default.toml --checkpoint runs/default/hr.pt --data hr --card --out runs/default/metrics.json > /dev/null
	$(PY) -m interact.cli evaluate --config configs/default.toml --checkpoint runs/default-marginal/hr.pt --data hr --card --out runs/default-marginal/metrics.json > /dev/null
	$(PY) -m interact.cli export --checkpoint runs/default/hr.pt --name interact --version 1 --metrics runs/default/metrics.json \
		--description "InteRACT (conditional on the robot's planned action), paper architecture, trained on generated stand-in data"
	$(PY) -m interact.cli export --checkpoint runs/default-marginal/hr.pt --name interact-marginal --version 1 --metrics runs/default-marginal/metrics.json \
		--description "Marginal baseline (the person's own history only), paper architecture, trained on generated stand-in data"

bench: $(VENV)/.all
	$(PY) benchmarks/model_latency.py --out benchmarks/results/model_latency.md

accuracy: $(VENV)/.all
	$(PY) -m interact.cli accuracy --out benchmarks/results

proto: $(VENV)/.all
	$(PY) -m server.grpc_api.generate

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
