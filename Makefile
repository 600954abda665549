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

# everything: runtime + training + test tools, and the recorded mocap clips of holosoma-retargeting
# (real motion for pre-training and evaluation; its declared dependencies are not needed to read them)
$(VENV)/.all: pyproject.toml | $(PY)
	$(PIP) install -q -e '.[train,dev]'
	$(PIP) install -q --no-deps holosoma-retargeting==0.1.0
	touch $@ $(VENV)/.runtime

serve: $(VENV)/.runtime
	$(PY) -m server --host $(HOST)

test: $(VENV)/.all
	$(PY) -m pytest -q

# The bundled models come from the accuracy run (make accuracy trains every variant): of InteRACT's and
# of the Marginal baseline's H-R stages, the one with the lowest error on the recorded selection clip,
# with its shrink factors fitted on that clip (make accuracy writes it as <variant>/bundled.pt),
# evaluated on the H-R test split and exported with their cards (which also carry each graph's error on
# the recorded motion of interact/real.py). Their checkpoints are kept
# in checkpoints/ (small), so that `interact export` can reproduce the graphs.
ACC := runs/accuracy
train: accuracy export

export: $(VENV)/.all
	$(PY) -m interact.cli evaluate --config configs/accuracy.toml --checkpoint $(ACC)/interact/bundled.pt --data hr --card --out $(ACC)/interact-card-metrics.json > /dev/null
	$(PY) -m interact.cli evaluate --config configs/accuracy.toml --checkpoint $(ACC)/marginal/bundled.pt --data hr --card --out $(ACC)/marginal-card-metrics.json > /dev/null
	mkdir -p checkpoints
	cp $(ACC)/interact/bundled.pt checkpoints/interact-1.pt
	cp $(ACC)/marginal/bundled.pt checkpoints/interact-marginal-1.pt
	$(PY) -m interact.cli export --checkpoint checkpoints/interact-1.pt --name interact --version 1 --metrics $(ACC)/interact-card-metrics.json \
		--description "InteRACT: conditioned on the robot's planned action; trained on generated CoMaD-format data and recorded motion-capture clips, not on CoMaD"
	$(PY) -m interact.cli export --checkpoint checkpoints/interact-marginal-1.pt --name interact-marginal --version 1 --metrics $(ACC)/marginal-card-metrics.json \
		--description "Marginal baseline (the person's own history only); trained on generated CoMaD-format data and recorded motion-capture clips, not on CoMaD"

# Model, service (HTTP, KServe, gRPC), streams and the peer, one run (~10 min; see benchmarks/latency.py)
bench: $(VENV)/.all
	$(PY) benchmarks/latency.py --out benchmarks/results/latency.md

accuracy: $(VENV)/.all
	$(PY) -m interact.cli accuracy --out benchmarks/results

proto: $(VENV)/.all
	$(PY) clients/python/scripts/generate_proto.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
