# One command to set up and run each job; the virtual environment is created on first use.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
export ECO_TORCHRL_DATA ?= $(abspath ../shared/data/ngsim)

# make test runs the suite on this many processes (pytest-xdist; 1: in this process, no workers)
WORKERS ?= auto

.PHONY: install install-all train evaluate test bench docs clean

# the minimal install: the core and the contributor's tools (tests of an absent extra skip and say why)
$(VENV)/.installed: pyproject.toml eco_torchrl/__init__.py  # the version lives in __init__.py
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install -q torch==2.13.0
	$(VENV)/bin/pip install -q -e '.[dev]'
	touch $@

# every optional part, so every test runs (sumo ~0.5 GB, ray ~0.4 GB): what .ci/run installs
$(VENV)/.installed-all: $(VENV)/.installed
	$(VENV)/bin/pip install -q -e '.[all]'
	touch $@

install: $(VENV)/.installed

install-all: $(VENV)/.installed-all

train: install        ## train on the embedded synthetic events (no data needed)
	$(PY) train.py $(ARGS)

evaluate: install     ## human + IDM rows (add ARGS="data=ngsim" for the paper's test events)
	$(PY) evaluate.py $(ARGS)

test: install         ## the linter, the docs site (strict: no broken page or link), then every test on $(WORKERS) workers (ARGS="-m 'not slow'": the quick ones)
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/ruff check .
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict  # (not --quiet: it hides the warnings that strict counts)
	$(PY) -m pytest -q $(if $(filter-out 1,$(WORKERS)),-n $(WORKERS) --dist worksteal) $(ARGS)

docs: install         ## the documentation site, served at http://127.0.0.1:8000 (mkdocs serve)
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs serve

bench: install-all   ## the benchmarks (the MPC and oracle benches need their extras)
	$(PY) -m eco_torchrl.bench all

clean:
	rm -rf $(VENV) outputs/* multirun site
