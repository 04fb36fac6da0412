# Set-up and the two main commands. `make test` and `make bench` work on a fresh machine.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: setup test bench lint clean

setup: $(STAMP)

$(STAMP): pyproject.toml constraints.txt setup.py ditree_envs/_ckernels.c
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -c constraints.txt -e ".[dev]"
	$(PY) -c "import torch, sys; v = torch.__version__; sys.exit(0 if v.startswith('2.13.0') else f'torch {v}, not the pinned 2.13.0: a dependency replaced it')"
	touch $(STAMP)

test: setup
	$(PY) -m pytest

bench: setup
	$(VENV)/bin/ditree-bench

lint: setup
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
