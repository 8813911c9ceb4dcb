# Every target sets itself up: a .venv with the package and its pinned dependencies.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
# The ray extra (pipeline/execution/distributed.py), installed only by the targets that use it: make all never waits for it.
RAY_STAMP := $(VENV)/.ray-stamp
# make benchmark BACKEND=ray: every run a Ray task (a local Ray instance; RAY_ADDRESS=HOST:PORT for a cluster).
BACKEND ?= local
MODELS := joint finger hand
# Conservative variants (no damping, equalities or limits) for the energy-conservation check.
CONSERVATIVE := joint finger
DATASETS := $(CONSERVATIVE:%=data/%_conservative.h5) $(MODELS:%=data/%.h5)
# The finger as it "really" is (models/finger_plant.xml: not its nominal model, models/finger.xml), for
# learning from what a real finger gives; make data writes it beside the default datasets.
PLANTS := finger_plant
DATA_CODE := $(addprefix pipeline/sim/,models.py constraints.py mechanics.py excitation.py plan.py simulate.py) \
             $(addprefix pipeline/data/,schema.py dataset.py generate.py sensors.py)

# What each runs folder trains: every learner on every default dataset, the paper's protocol
# (section IV-A) on the joint, and the conservative comparison on the conservative variants.
LEARNERS := nn node hnn phnn structured physical
PAPER_LEARNERS := nn hnn phnn physical
CONSERVATIVE_LEARNERS := nn node hnn

# Runs, evaluations and recordings are independent and each single-threaded (a run's torch
# threads are 1 so that it is the same under any load): make runs them side by side, a job per core.
JOBS ?= $(shell nproc 2>/dev/null || echo 2)
MAKEFLAGS += --jobs=$(JOBS)
# Runs side by side would interleave their output: each target's is kept together. The long stages that run
# one command at a time over every core (the benchmark, the sweep, the ladder) print their progress as it comes.
ONE_AT_A_TIME := benchmark sweep ladder bench profile scaling import-demo
ifneq ($(filter-out $(ONE_AT_A_TIME),$(or $(MAKECMDGOALS),all)),)
MAKEFLAGS += --output-sync=target
endif

.PHONY: all setup test lint models data export lerobot-check import-demo train evaluate replay bench profile scaling benchmark sweep ladder clean
# A failed recipe (a diverged training run, say) must not leave its target behind as if done.
.DELETE_ON_ERROR:
.SECONDEXPANSION:

# evaluate and replay pull in the data and the runs they need; make starts the longest chains first
# (FOLDERS' order), so that the 2 cores stay busy to the end.
all: setup models evaluate replay

$(STAMP): pyproject.toml requirements.lock
	@$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), f"Python >= 3.11 needed, got {sys.version.split()[0]}"'
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check --no-compile -c requirements.lock -e '.[dev]'
	@# pip compiles the bytecode one file at a time; compileall uses every core (third-party files that
	@# do not compile are skipped, as pip skips them).
	$(PY) -m compileall -q -j 0 $(VENV)/lib > /dev/null || true
	touch $@

setup: $(STAMP)

$(RAY_STAMP): $(STAMP)
	$(PY) -m pip install --quiet --disable-pip-version-check -c requirements.lock -e '.[ray]'
	touch $@

# CI tests the Ray backend too (tests/execution/test_distributed.py), on a local instance of the machine's cores.
# One pytest worker per logical CPU (pytest-xdist), each test file whole on one worker, so that a file's
# module fixtures (its trained runs) are made once.
test: setup $(RAY_STAMP)
	$(PY) -m pytest -n logical --dist loadfile

lint: setup
	$(PY) -m ruff check pipeline tests

models: setup
	$(PY) -m pipeline models

# ---------------------------------------------------------------- data: rebuilt when its model or the generator changes

# Sizes, stated per file: the hand costs ~10x the finger per step; the joint's conservative
# trajectories are 400 s (100 of its 4 s periods), so it takes half the conservative default of 40.
DATA_FLAGS_hand := --trajectories 60
# What a real finger's encoders give, stored beside the exact arrays (pipeline/data/sensors.py): 1 mrad of
# noise on every joint angle, about a 12-bit encoder's; the exact arrays are the same with or without it.
SENSORS := --noise q=0.001
DATA_FLAGS_finger := $(SENSORS)
DATA_FLAGS_finger_plant := $(SENSORS)
DATA_FLAGS_joint_conservative := --trajectories 20
DATA_FLAGS_mass_spring_conservative := --trajectories 20

data: $(DATASETS) $(PLANTS:%=data/%.h5)

# make data BACKEND=ray [RAY_ADDRESS=HOST:PORT]: the same files, bit for bit, from Ray tasks.
DATA_BACKEND := $(if $(filter ray,$(BACKEND)),--backend ray$(if $(RAY_ADDRESS), --address $(RAY_ADDRESS)))
DATA_NEEDS := setup $(if $(filter ray,$(BACKEND)),$(RAY_STAMP))

data/%.h5: models/%.xml $(DATA_CODE) | $(DATA_NEEDS)
	$(PY) -m pipeline data --model $* --out $@ --overwrite $(DATA_FLAGS_$*) $(DATA_BACKEND)

data/%_conservative.h5: models/%.xml $(DATA_CODE) | $(DATA_NEEDS)
	$(PY) -m pipeline data --model $* --conservative --out $@ --overwrite $(DATA_FLAGS_$*_conservative) \
	    $(DATA_BACKEND)

# The default datasets as LeRobot v3 folders (pipeline/data/export.py), for other tools; not part of all.
export: $(MODELS:%=exports/%/meta/info.json)

exports/%/meta/info.json: data/%.h5 pipeline/data/export.py | setup
	$(PY) -m pipeline export --data $< --format lerobot --out exports/$* --overwrite

# The export read by the real LeRobot (tools/lerobot_check.py), in a venv of its own: lerobot's pins
# conflict with ours. Small datasets are written with .venv, then checked offline. Not part of test.
LEROBOT_VENV := .venv-lerobot
LEROBOT_PY := $(LEROBOT_VENV)/bin/python
LEROBOT_STAMP := $(LEROBOT_VENV)/.installed-stamp
LEROBOT_CHECK := exports/lerobot-check
# finger: vector features and a joint equality; joint: features of width one (plain values per frame).
LEROBOT_CHECK_MODELS := finger joint

$(LEROBOT_STAMP): tools/lerobot-requirements.txt
	test -x $(LEROBOT_PY) || $(PYTHON) -m venv $(LEROBOT_VENV)
	$(LEROBOT_PY) -m pip install --quiet --disable-pip-version-check --no-deps -r tools/lerobot-requirements.txt
	@# lerobot's own requirements (torch<2.11, rerun-sdk, opencv, wandb, ...) are not what it needs here.
	$(LEROBOT_PY) -m pip install --quiet --disable-pip-version-check --no-deps lerobot==0.4.4
	touch $@

lerobot-check: setup $(LEROBOT_STAMP)
	rm -rf $(LEROBOT_CHECK) && mkdir -p $(LEROBOT_CHECK)
	set -e; for m in $(LEROBOT_CHECK_MODELS); do \
	    $(PY) -m pipeline data --model $$m --out $(LEROBOT_CHECK)/$$m.h5 --trajectories 12 --seconds 1 --overwrite; \
	    $(PY) -m pipeline export --data $(LEROBOT_CHECK)/$$m.h5 --format lerobot --out $(LEROBOT_CHECK)/$$m; \
	    HF_HUB_OFFLINE=1 HF_HOME=$(LEROBOT_CHECK)/hf-home $(LEROBOT_PY) tools/lerobot_check.py $(LEROBOT_CHECK)/$$m; \
	done

# Your own finger's logs (docs/own-finger.md), shown on the plant: its observations written as a logger writes
# them (truth stripped, degrees, a timestamp column with 0.2 ms of jitter; the first IMPORT_DEMO_TRAJECTORIES of each
# split), imported for the nominal MJCF, sysid fitted to them (IMPORT_DEMO_SYSID), the fit written as an MJCF,
# evaluated and replayed. Not part of all.
IMPORT_DEMO := imports/plant
IMPORT_DEMO_TRAJECTORIES := 4
IMPORT_DEMO_SYSID := --sysid-trajectories 2 --sysid-iters 8
import-demo: data/finger_plant.h5 | setup
	@mkdir -p $(IMPORT_DEMO)
	$(PY) -m pipeline export --data $< --format csv --strip-truth --units deg --jitter 0.0002 \
	    --trajectories $(IMPORT_DEMO_TRAJECTORIES) --out $(IMPORT_DEMO)/plant.csv --overwrite
	$(PY) -m pipeline import --model models/finger.xml --from $(IMPORT_DEMO)/plant.csv --units deg \
	    --out $(IMPORT_DEMO)/plant.h5 --overwrite
	$(PY) -m pipeline check --data $(IMPORT_DEMO)/plant.h5
	$(PY) -m pipeline train --data $(IMPORT_DEMO)/plant.h5 --learner sysid --runs $(IMPORT_DEMO)/runs \
	    $(IMPORT_DEMO_SYSID) --export-mjcf $(IMPORT_DEMO)/fitted.xml --quiet
	$(PY) -m pipeline evaluate --runs $(IMPORT_DEMO)/runs
	$(PY) -m pipeline replay --runs $(IMPORT_DEMO)/runs --trajectory 0 --out $(IMPORT_DEMO)/plant.rrd

# ---------------------------------------------------------------- training: runs/<folder>/<learner>/

# $(1): runs folder, $(2): its dataset, $(3): learners, $(4): their flags. One process trains the
# group one run after another (torch is imported once, and each run is the same as alone); each
# runs/<folder>/<learner>/run.json is written last, so an interrupted run is redone. The learner
# kind and its preset are recorded in run.json; the evaluation reads them from there.
comma := ,
space := $(subst ,, )
define RUNS_GROUP
RUNS_$(1) += $(3:%=runs/$(1)/%/run.json)
$(3:%=runs/$(1)/%/run.json) &: $(2) | setup
	$$(PY) -m pipeline train --data $(2) --runs runs/$(1) --learner $(subst $(space),$(comma),$(strip $(3))) $(4) --quiet
endef
$(eval $(call RUNS_GROUP,joint_conservative,data/joint_conservative.h5,nn node))
$(eval $(call RUNS_GROUP,finger_conservative,data/finger_conservative.h5,nn node))
# Without damping, hnn integrates with implicit midpoint: symplectic, so its own energy stays bounded.
$(eval $(call RUNS_GROUP,joint_conservative,data/joint_conservative.h5,hnn,--integrator midpoint))
$(eval $(call RUNS_GROUP,finger_conservative,data/finger_conservative.h5,hnn,--integrator midpoint))
$(eval $(call RUNS_GROUP,hand,data/hand.h5,$(LEARNERS)))
$(eval $(call RUNS_GROUP,finger,data/finger.h5,$(LEARNERS)))
$(eval $(call RUNS_GROUP,joint,data/joint.h5,$(LEARNERS)))
$(eval $(call RUNS_GROUP,joint_paper,data/joint.h5,$(PAPER_LEARNERS),--preset paper))

FOLDERS := joint_conservative hand finger finger_conservative joint joint_paper
train: $(foreach f,$(FOLDERS),$(RUNS_$(f)))

# ---------------------------------------------------------------- evaluation and replay

# The paper evaluates free responses at 1, 5 and 10 s. The conservative folders are judged on
# the energy after their whole trajectories (about 100 periods), which the evaluation adds itself.
EVAL_FLAGS_joint_paper := --horizons 1,5,10 --excitation free,free_velocity
EVAL_FLAGS_joint_conservative := --horizons 1,5 --max-trajectories 3
EVAL_FLAGS_finger_conservative := --horizons 1,5 --max-trajectories 6

evaluate: $(FOLDERS:%=runs/%/results.json)

runs/%/results.json: $$(RUNS_$$*)
	$(PY) -m pipeline evaluate --runs runs/$* $(EVAL_FLAGS_$*)

replay: $(MODELS:%=recordings/%.rrd)

recordings/%.rrd: $$(RUNS_$$*)
	@mkdir -p recordings
	$(PY) -m pipeline replay --runs runs/$* --trajectory 0 --out $@

bench: setup
	$(PY) -m pipeline bench

# docs/speed.md's profile block: where each learner's training step goes on every shipped model, and
# torch.compile's step times and compile times on the finger (about 20 min on 2 cores, most of it compiling).
profile: setup
	$(PY) -m pipeline profile $(MODELS) --out docs/speed/profile.json --readme docs/speed.md

# docs/scaling.md's table: the hand's trajectories per second per core with 1 and 2 Ray workers and
# in process, the HDF5 write rate, and the file size per 1,000 trajectories (about 80 s on 2 cores), into the README.
scaling: $(RAY_STAMP)
	$(PY) -m pipeline scaling --readme docs/scaling.md

# The protocol behind the README's headline (pipeline/benchmarks/protocol.py): every learner tuned by the
# same search on val, 3 seeds, one budget, plateau stopping; benchmark/<dataset>/results.json.
# Each dataset's runs use every core; a finished run is never redone, so an interrupted benchmark
# resumes. The conservative variants, and the HNN paper's ideal mass-spring (models/mass_spring.xml,
# H = q^2 + p^2, benchmark only), compare hnn (implicit midpoint) with the plain learners.
BENCHMARK_CONSERVATIVE := --learners nn,node,accel,hnn --set hnn:integrator=midpoint --max-trajectories 3

BENCHMARK_DATASETS := $(DATASETS) data/mass_spring_conservative.h5
BENCHMARK_BACKEND := --backend $(BACKEND)$(if $(RAY_ADDRESS), --address $(RAY_ADDRESS))
# --judged-on: the target sets (pipeline/evaluation/targets.py) each group's datasets are judged on,
# recorded in their results.json, from which pipeline results reads them back (make sweep shares them).
JUDGED_ON_hand := vs_plain,identified
JUDGED_ON_finger := vs_plain
benchmark: $(BENCHMARK_DATASETS) | setup $(if $(filter ray,$(BACKEND)),$(RAY_STAMP))
	$(PY) -m pipeline benchmark --out benchmark --data data/hand.h5 --judged-on $(JUDGED_ON_hand) $(BENCHMARK_BACKEND)
	$(PY) -m pipeline benchmark --out benchmark --data data/finger.h5 --judged-on $(JUDGED_ON_finger) \
	    $(BENCHMARK_BACKEND)
	$(PY) -m pipeline benchmark --out benchmark --data data/joint.h5 $(BENCHMARK_BACKEND)
	$(PY) -m pipeline benchmark --out benchmark --data data/joint_conservative.h5 \
	    --data data/finger_conservative.h5 $(BENCHMARK_CONSERVATIVE) --judged-on hnn_energy $(BENCHMARK_BACKEND)
	$(PY) -m pipeline benchmark --out benchmark --data data/mass_spring_conservative.h5 \
	    $(BENCHMARK_CONSERVATIVE) --judged-on hnn_energy_vs_plain $(BENCHMARK_BACKEND)
	@# The records the docs quote are kept with them, so that their blocks are checked anywhere (tests/test_docs.py).
	mkdir -p docs/benchmark
	for d in $(BENCHMARK_DATASETS:data/%.h5=%); do cp benchmark/$$d/results.json docs/benchmark/$$d.json; done
	$(PY) -m pipeline results --readme docs/benchmark.md docs/benchmark/*.json
	$(PY) -m pipeline results --headline --readme README.md docs/benchmark/*.json

# How much data structure saves (pipeline/benchmarks/sweep.py): the benchmark's protocol on the finger and
# the hand at 1/16, 1/4 and all of their training trajectories, with the same val, test and test_ood.
# The whole split is make benchmark's own folder (benchmark/<dataset>/, judged on the same sets), so what
# make benchmark trained is not trained again; an interrupted sweep resumes.
SWEEP_DATASETS := hand finger
sweep: $(SWEEP_DATASETS:%=data/%.h5) | setup $(if $(filter ray,$(BACKEND)),$(RAY_STAMP))
	$(PY) -m pipeline sweep --out benchmark/sweep --full benchmark --data data/hand.h5 --judged-on $(JUDGED_ON_hand) \
	    --sweep-targets physical_at_every_size $(BENCHMARK_BACKEND)
	$(PY) -m pipeline sweep --out benchmark/sweep --full benchmark --data data/finger.h5 \
	    --judged-on $(JUDGED_ON_finger) --sweep-targets neural_structured_at_1/16,physical_at_every_size \
	    $(BENCHMARK_BACKEND)
	mkdir -p docs/sweep
	for d in $(SWEEP_DATASETS); do cp benchmark/sweep/$$d/results.json docs/sweep/$$d.json; \
	    cp benchmark/sweep/$$d/sweep.png docs/sweep/$$d.png; done
	$(PY) -m pipeline sweep --readme README.md --records docs/sweep/*.json

# The knowledge ladder (pipeline/benchmarks/ladder.py): every learner by what it is given (nothing, energy
# structure, the topology, the nominal MJCF) on exact labels of the nominal finger, on its noisy q alone, and
# on the noisy q of the plant (models/finger_plant.xml). Every torch learner gets make benchmark's search,
# seeds and budget; sysid its own iteration budget, stated here; an interrupted ladder resumes. On exact
# labels, the learners that take no prior are make benchmark's own finger folder (--full: trained once for
# both, judged on the same sets). Its time on 2 cores is in the table's line.
LADDER_LEARNERS := nn,node,accel,hnn,phnn,structured,physical,sysid,residual
LADDER_BUDGET := --set sysid:trajectories=4 --set sysid:max_iters=15
ladder: data/finger.h5 data/finger_plant.h5 | setup $(if $(filter ray,$(BACKEND)),$(RAY_STAMP))
	$(PY) -m pipeline ladder --nominal data/finger.h5 --plant data/finger_plant.h5 --prior models/finger.xml \
	    --out benchmark/ladder --full benchmark --judged-on $(JUDGED_ON_finger) --learners $(LADDER_LEARNERS) \
	    $(LADDER_BUDGET) $(BENCHMARK_BACKEND)
	mkdir -p docs/ladder
	cp benchmark/ladder/ladder.json docs/ladder/ladder.json
	$(PY) -m pipeline ladder --record docs/ladder/ladder.json --readme docs/ladder.md
	$(PY) -m pipeline ladder --record docs/ladder/ladder.json --readme README.md

# make benchmark sweep ladder: the sweep and the ladder start from the benchmark's folders, and each uses every
# core, so they run one after another.
ifneq ($(filter benchmark,$(MAKECMDGOALS)),)
sweep ladder: | benchmark
endif
ifneq ($(filter sweep,$(MAKECMDGOALS)),)
ladder: | sweep
endif

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache .ruff_cache
