# Every target sets itself up: a .venv with the package and its pinned dependencies.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.PHONY: all setup test lint models clean

all: setup models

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

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache .ruff_cache
