# Every target sets itself up: a .venv with the package and its pinned dependencies.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
MODELS := joint finger hand
# Conservative variants (no damping, equalities or limits) for the energy-conservation check.
CONSERVATIVE := joint finger
DATASETS := $(MODELS:%=data/%.h5) $(CONSERVATIVE:%=data/%_conservative.h5)
DATA_CODE := pipeline/simulate.py pipeline/excitation.py pipeline/constraints.py pipeline/dataset.py
# Every learner on every dataset; structured_physical is `--model structured --physical`.
LEARNERS := nn node hnn phnn structured structured_physical
# The paper's protocol (section IV-A, `--preset paper`) on the single joint.
PAPER_LEARNERS := nn hnn phnn structured_physical
CONSERVATIVE_LEARNERS := nn node hnn
RUN_DIRS := $(foreach d,$(MODELS),$(foreach k,$(LEARNERS),runs/$(d)/$(k))) \
            $(foreach k,$(PAPER_LEARNERS),runs/joint_paper/$(k)) \
            $(foreach d,$(CONSERVATIVE),$(foreach k,$(CONSERVATIVE_LEARNERS),runs/$(d)_conservative/$(k)))
RESULT_DIRS := $(MODELS:%=runs/%) runs/joint_paper $(CONSERVATIVE:%=runs/%_conservative)

.PHONY: all setup test lint models data train evaluate replay bench clean
# A failed recipe (a diverged training run, say) must not leave its target behind as if done.
.DELETE_ON_ERROR:
.SECONDEXPANSION:

all: setup models data train evaluate replay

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

data/%_conservative.h5: models/%.xml $(DATA_CODE) pipeline/models.py | setup
	$(PY) -m pipeline data --model $* --conservative --out $@ --overwrite

# runs/<dataset>/<learner>/run.json is written last, so an interrupted run is redone.
dataset_of = $(patsubst %_paper,%,$(word 1,$(subst /, ,$1)))
learner_of = $(word 2,$(subst /, ,$1))
train_flags = --model $(patsubst %_physical,%,$(call learner_of,$1)) \
              $(if $(findstring _physical,$(call learner_of,$1)),--physical) \
              $(if $(findstring _paper,$(word 1,$(subst /, ,$1))),--preset paper) \
              $(if $(findstring _conservative,$(word 1,$(subst /, ,$1))),$(if $(filter hnn,$(call learner_of,$1)),--integrator midpoint))

train: $(RUN_DIRS:%=%/run.json)

runs/%/run.json: data/$$(call dataset_of,$$*).h5 | setup
	$(PY) -m pipeline train --data $< --out runs/$* $(call train_flags,$*) --quiet

evaluate: $(RESULT_DIRS:%=%/results.json)

runs/joint_paper/results.json: $(PAPER_LEARNERS:%=runs/joint_paper/%/run.json)
	$(PY) -m pipeline evaluate --runs runs/joint_paper --horizons 1,5,10 --excitation free,free_velocity

# 100 slowest periods: 400 s for the joint, 60 s for the finger.
runs/joint_conservative/results.json: $(CONSERVATIVE_LEARNERS:%=runs/joint_conservative/%/run.json)
	$(PY) -m pipeline evaluate --runs runs/joint_conservative --horizons 1,5,400 --max-trajectories 3

runs/finger_conservative/results.json: $(CONSERVATIVE_LEARNERS:%=runs/finger_conservative/%/run.json)
	$(PY) -m pipeline evaluate --runs runs/finger_conservative --horizons 1,5,60 --max-trajectories 6

runs/%/results.json: $$(foreach k,$$(LEARNERS),runs/$$*/$$(k)/run.json)
	$(PY) -m pipeline evaluate --runs runs/$*

replay: $(MODELS:%=recordings/%.rrd)

recordings/%.rrd: $$(foreach k,$$(LEARNERS),runs/$$*/$$(k)/run.json)
	@mkdir -p recordings
	$(PY) -m pipeline replay --runs runs/$* --trajectory 0 --out $@

bench: setup
	$(PY) -m pipeline bench

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache .ruff_cache
