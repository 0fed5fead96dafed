# One command to set up and run each job; the virtual environment is created on first use.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
export ECO_TORCHRL_DATA ?= $(abspath ../shared/data/ngsim)

.PHONY: install train evaluate test bench docs clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install -q torch==2.13.0
	$(VENV)/bin/pip install -q -e '.[dev,docs,sumo,fastsim,oracle,mpc,stress,calibrate,sweeps,ray]'  # every optional part, so every test runs (sumo ~0.5 GB, ray ~0.4 GB)
	touch $@

install: $(VENV)/.installed

train: install        ## train on the embedded synthetic events (no data needed)
	$(PY) train.py $(ARGS)

evaluate: install     ## human + IDM rows (add ARGS="data=ngsim" for the paper's test events)
	$(PY) evaluate.py $(ARGS)

test: install         ## the linter, the docs site (strict: no broken page or link), then every test (ARGS="-m 'not slow'": the quick ones)
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/ruff check .
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict --quiet
	$(PY) -m pytest -q $(ARGS)

docs: install         ## the documentation site, served at http://127.0.0.1:8000 (mkdocs serve)
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs serve

bench: install
	$(PY) -m eco_torchrl.bench all

clean:
	rm -rf $(VENV) outputs/* multirun site
