# Two commands on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEMO_DIR ?= demo

.PHONY: venv demo test bench results peers clean

venv: $(STAMP)

# torch first, pinned: the CPU wheel on disk; any other version pulls a multi-GB CUDA build.
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/fgloc demo --out $(DEMO_DIR)

test: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 --durations=15

bench: $(STAMP)
	for b in benchmarks/bench_*.py; do $(BIN)/python $$b || exit 1; done

# docs/results.md from benchmarks/results/*.json (tests/test_results_doc.py checks it is up to date).
results: | $(STAMP)
	$(BIN)/python benchmarks/make_results.py

# OpenCV contrib's ellipse detectors, in their own venv (contrib cannot share one with the project's
# opencv-python-headless), on the patch set that benchmarks/bench_ellipse.py saves.
# ELSDC_DATA=DIR: also the real photographs with ground truth (bench_ellipse.py --data DIR).
PEERS := .peers/venv
ELSDC_DATA ?=
PEER_DATA := $(if $(ELSDC_DATA),--data $(ELSDC_DATA))
peers: $(STAMP)
	test -x $(PEERS)/bin/python || $(PYTHON) -m venv $(PEERS)
	$(PEERS)/bin/pip install -q numpy opencv-contrib-python-headless
	test -f .peers/ellipse_patchset.npz || $(BIN)/python benchmarks/bench_ellipse.py $(PEER_DATA)
	$(PEERS)/bin/python benchmarks/peers_ellipse.py $(PEER_DATA)
	$(BIN)/python benchmarks/bench_ellipse.py --score-peers $(PEER_DATA)
	test -f benchmarks/results/tracking.json || $(BIN)/python benchmarks/bench_tracking.py
	$(BIN)/python benchmarks/bench_tracking.py --only-peers

clean:
	rm -rf $(VENV) $(DEMO_DIR) build *.egg-info
