# Every target sets itself up: a .venv with the package and its pinned dependencies.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
MODELS := joint finger hand
DATASETS := $(MODELS:%=data/%.h5)
DATA_CODE := pipeline/simulate.py pipeline/excitation.py pipeline/constraints.py pipeline/dataset.py

.PHONY: all setup test lint models data bench clean

all: setup models data

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), f"Python >= 3.11 needed, got {sys.version.split()[0]}"'
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -e '.[dev]'
	touch $@

setup: $(STAMP)

test: setup
	$(PY) -m pytest

lint: setup
	$(PY) -m ruff check pipeline tests

models: setup
	$(PY) -m pipeline models

# Ground truth: rebuilt when its model or the generator changes.
data: $(DATASETS)

data/%.h5: models/%.xml $(DATA_CODE) | setup
	$(PY) -m pipeline data --model $* --out $@ --overwrite

bench: setup
	$(PY) -m pipeline bench

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache .ruff_cache
