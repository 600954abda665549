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

# The bundled models come from the accuracy run (make accuracy trains every variant): InteRACT + Align
# and the Marginal baseline, evaluated on the H-R test split and exported with their cards. Their
# checkpoints are kept in checkpoints/ (small), so that `interact export` can reproduce the graphs.
ACC := runs/accuracy
train: accuracy export

export: $(VENV)/.all
	$(PY) -m interact.cli evaluate --config configs/accuracy.toml --checkpoint $(ACC)/interact/hr_align.pt --data hr --card --out $(ACC)/interact-card-metrics.json > /dev/null
	$(PY) -m interact.cli evaluate --config configs/accuracy.toml --checkpoint $(ACC)/marginal/hr.pt --data hr --card --out $(ACC)/marginal-card-metrics.json > /dev/null
	mkdir -p checkpoints
	cp $(ACC)/interact/hr_align.pt checkpoints/interact-1.pt
	cp $(ACC)/marginal/hr.pt checkpoints/interact-marginal-1.pt
	$(PY) -m interact.cli export --checkpoint checkpoints/interact-1.pt --name interact --version 1 --metrics $(ACC)/interact-card-metrics.json \
		--description "InteRACT + Align: conditioned on the robot's planned action; trained on generated stand-in data, not on CoMaD"
	$(PY) -m interact.cli export --checkpoint checkpoints/interact-marginal-1.pt --name interact-marginal --version 1 --metrics $(ACC)/marginal-card-metrics.json \
		--description "Marginal baseline (the person's own history only); trained on generated stand-in data, not on CoMaD"

# Model, service (HTTP, KServe, gRPC), streams and the peer, one run (~10 min; see benchmarks/latency.py)
bench: $(VENV)/.all
	$(PY) benchmarks/latency.py --out benchmarks/results/latency.md

accuracy: $(VENV)/.all
	$(PY) -m interact.cli accuracy --out benchmarks/results

proto: $(VENV)/.all
	$(PY) clients/python/scripts/generate_proto.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
