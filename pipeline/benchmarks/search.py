"""The benchmark's search (``Protocol.search``) and the runs it is made of: each kind's setting chosen on val at seed 0,
by a grid (every learning-rate factor, then the multi-step loss at the best of them) or by successive halving.

A run of the benchmark is a ``Job``: a kind, its options and its folder. A run whose folder holds a finished run
of the same key (``pipeline.runs.writer.run_key``: its kind, dataset, options and code) is that run, never
trained again, so that an interrupted benchmark resumes where it stopped.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.benchmarks.protocol import DEFAULT_SETTING, Protocol, parse_setting, setting_name
from pipeline.data.dataset import sha256
from pipeline.execution.local import Mapper, local_map, longest_first
from pipeline.execution.progress import Countdown
from pipeline.files import atomic_write_text
from pipeline.kinds import REGISTRY
from pipeline.records.codec import Record
from pipeline.records.run import RunRecord, read_run
from pipeline.runs.kind import Kind, RunFailed
from pipeline.runs.options import OBSERVED
from pipeline.runs.writer import finished
from pipeline.training.tuning import Tried, halving, winner

HALVING_REDUCTION = 3  # each rung keeps the best third
# What follows the search, named in its progress lines: their time to go is the search's alone.
AFTER_SEARCH = "the seed runs and their evaluation"


@dataclasses.dataclass(frozen=True)
class Job:
    """One training run of the benchmark: a kind, its options (its config's fields) and where it goes."""

    data: Path
    out: Path
    kind: str
    options: Mapping[str, Any]


def already_trained(job: Job) -> RunRecord | None:
    """The record of the finished run of the job's key in its folder; None where there is none, or another's (or
    where the key cannot be made: a prior not there yet, which the training refuses in its own words)."""
    kind = REGISTRY[job.kind]
    try:
        key = kind.key(kind.configure(job.options), sha256(job.data))
    except (ValueError, OSError):
        return None
    return finished(job.out, key)


def train_job(job: Job) -> RunRecord:
    """Trains one run unless its folder holds the finished run of its key; returns its record (in a worker
    process). A folder whose run has another key (other options, another dataset or code) is trained again."""
    done = already_trained(job)
    if done is not None:
        return done
    kind = REGISTRY[job.kind]
    try:
        return kind.train(kind.configure(job.options), job.data, job.out)
    except RunFailed:  # its record says why, and it competes as infinitely wrong
        return read_run(job.out)


def run_options(kind: Kind, protocol: Protocol, *, setting: str, seed: int, epochs: int,
             prior: str | None) -> dict[str, Any]:
    """What a run of ``kind`` is given: the budget, stopping and setting for a kind with a learning rate, what
    it observes, its prior, and the protocol's overrides for it."""
    out: dict[str, Any] = {}
    if kind.tunable:
        lr_factor, rollout = parse_setting(setting)
        out.update(lr=kind.default_lr * lr_factor, seed=seed, epochs=epochs, steps_per_epoch=protocol.steps_per_epoch,
                   stop="plateau", patience=protocol.patience)
        if rollout:
            out.update(rollout_steps=rollout, rollout_start=min(2, rollout))
        if protocol.train_trajectories:
            out.update(train_trajectories=protocol.train_trajectories)
    out.update(observations=protocol.observations)
    if kind.takes_prior and prior is not None:
        out.update(prior=prior)
    out.update(dict(dict(protocol.overrides).get(kind.name, ())))
    return out


def _val(record: RunRecord) -> float:
    value = record.best.val_rollout_rmse
    return value if value is not None and np.isfinite(value) else np.inf


def finite(value: float | None) -> float | None:
    """JSON's stand-in for a non-finite number: null (a diverged run)."""
    return None if value is None or not np.isfinite(value) else float(value)


@dataclasses.dataclass(frozen=True)
class Searched:
    """A kind's search: the setting chosen, every candidate's 1 s validation RMSE and training seconds."""

    chosen: str
    candidates: Mapping[str, float | None]
    seconds: Mapping[str, float]
    stopped: Mapping[str, str] = dataclasses.field(default_factory=dict)  # halving: why each candidate stopped


@dataclasses.dataclass(frozen=True)
class HalvingJob:
    """One kind's successive-halving search: its candidate settings' options, tried in order."""

    data: Path
    out: Path
    kind: str
    candidates: tuple[tuple[str, Mapping[str, Any]], ...]
    min_epochs: int


HALVING_JSON = "halving.json"  # a kind's finished search (``Halved``)
HALVING_DIR = "halving"  # beside the grid's search/: the two never share a run folder


@dataclasses.dataclass(frozen=True)
class Halved(Record):
    """``halving.json``: a kind's finished search, its candidates' options and what every one did."""

    candidates: Mapping[str, Mapping[str, Any]]
    min_epochs: int
    tried: Mapping[str, Tried]


def _halving_job(job: HalvingJob) -> dict[str, Tried]:
    """A kind's search unless its halving.json holds one of the same candidates; what every candidate did (in a
    worker process)."""
    path = job.out / HALVING_JSON
    asked = Halved(candidates=json.loads(json.dumps({name: dict(o) for name, o in job.candidates})),
                   min_epochs=job.min_epochs, tried={})
    if path.is_file():
        written = Halved.from_dict(json.loads(path.read_text()))
        if dataclasses.replace(written, tried={}) == asked:
            return dict(written.tried)
    kind = REGISTRY[job.kind]
    tried = halving({name: kind.configure(options) for name, options in job.candidates}, job.data, job.out,
                    min_epochs=job.min_epochs, reduction_factor=HALVING_REDUCTION)
    atomic_write_text(path, json.dumps(dataclasses.replace(asked, tried=tried).to_dict(), indent=1))
    return tried


def _halving(data: Path, root: Path, protocol: Protocol, tunable: Sequence[Kind], priors: Mapping[str, str | None],
             mapper: Mapper, progress: Callable[[str], None] | None) -> dict[str, Searched]:
    """The successive-halving search: per kind, every lr factor (the default first), with and without the multi-step
    loss where it applies, one job per kind."""
    observed = protocol.observations == OBSERVED
    factors = sorted(protocol.lr_factors, key=lambda f: abs(np.log(f)))  # the kind's own default first
    jobs = []
    for kind in tunable:
        rolls = [protocol.rollout_steps] if observed else \
            [0, *([protocol.rollout_steps] if protocol.rollout_steps and kind.multi_step else [])]
        candidates = tuple((setting_name(f, r), run_options(kind, protocol, setting=setting_name(f, r), seed=0,
                                                          epochs=protocol.search_epochs, prior=priors[kind.name]))
                           for r in rolls for f in factors)
        jobs.append(HalvingJob(data, root / HALVING_DIR / kind.name, kind.name, candidates,
                               protocol.halving_min_epochs))
    countdown = None if progress is None else Countdown(progress, f"{Path(data).stem}: searches", [0.0] * len(jobs),
                                                        then=AFTER_SEARCH)
    done = mapper(_halving_job, jobs, protocol.pool_size, countdown)
    out = {}
    for job, tried in zip(jobs, done, strict=True):
        chosen = winner(tried) or next(iter(tried))  # every candidate diverged: the first, which diverges too
        out[job.kind] = Searched(chosen=chosen, candidates={n: finite(t.val_rollout_rmse) for n, t in tried.items()},
                                 seconds={n: t.seconds for n, t in tried.items()},
                                 stopped={n: t.stopped for n, t in tried.items()})
    return out


def countdown(say: Callable[[str], None] | None, what: str, jobs: Sequence[Job],
               expected: Sequence[float] | None = None, then: str = "") -> Countdown | None:
    """A progress line per finished job of the batch (none without ``say``); the runs already there count as done."""
    if say is None:
        return None
    return Countdown(say, what, expected or [0.0] * len(jobs), already=[already_trained(j) is not None for j in jobs],
                     then=then)


def search(data: Path, root: Path, protocol: Protocol, kinds: Sequence[Kind], *, priors: Mapping[str, str | None],
           mapper: Mapper = local_map, progress: Callable[[str], None] | None = None) -> dict[str, Searched]:
    """The search (``Protocol.search``) for each kind with a learning rate and no setting given
    (``Protocol.settings``); the others keep their own setting."""
    given = dict(protocol.settings)
    tunable = [k for k in kinds if k.tunable and k.name not in given]
    run = _halving if protocol.search == "halving" else _grid
    searched = run(data, root, protocol, tunable, priors, mapper, progress) if tunable else {}
    return {k.name: searched.get(k.name) or Searched(given.get(k.name, DEFAULT_SETTING), {}, {}) for k in kinds}


def _grid(data: Path, root: Path, protocol: Protocol, tunable: Sequence[Kind], priors: Mapping[str, str | None],
          mapper: Mapper, progress: Callable[[str], None] | None) -> dict[str, Searched]:
    """The grid search: every lr factor to ``search_epochs``, then, on exact labels, the multi-step candidate at the
    best of them for the kinds with a field."""
    def job(kind: Kind, lr_factor: float, rollout: int) -> Job:
        setting = setting_name(lr_factor, rollout)
        options = run_options(kind, protocol, setting=setting, seed=0, epochs=protocol.search_epochs,
                           prior=priors[kind.name])
        return Job(data, root / "search" / kind.name / setting, kind.name, options)

    # From observations every run trains on the multi-step loss: the learning rate is the whole search.
    observed = protocol.observations == OBSERVED
    first_rollout = protocol.rollout_steps if observed else 0
    first = [job(k, f, first_rollout) for k in tunable for f in protocol.lr_factors]
    rollout_kinds = [k for k in tunable if protocol.rollout_steps and k.multi_step and not observed]
    then = f"the multi-step search runs, {AFTER_SEARCH}" if rollout_kinds else AFTER_SEARCH
    records = dict(zip([(j.kind, j.out.name) for j in first],
                       mapper(train_job, first, protocol.pool_size,
                              countdown(progress, f"{Path(data).stem}: search runs", first, then=then)),
                       strict=True))
    best_lr = {k.name: min(protocol.lr_factors, key=lambda f, k=k: _val(records[(k.name,
                                                                                   setting_name(f, first_rollout))]))
               for k in tunable}
    second = [job(k, best_lr[k.name], protocol.rollout_steps) for k in rollout_kinds]
    # A kind's multi-step run costs in proportion to its one-sample runs: the slowest start first.
    expected = [max(records[(k.name, setting_name(f, first_rollout))].seconds for f in protocol.lr_factors)
                for k in rollout_kinds]
    records.update(zip([(j.kind, j.out.name) for j in second],
                       longest_first(mapper, train_job, second, protocol.pool_size, expected,
                                     countdown(progress, f"{Path(data).stem}: multi-step search runs", second,
                                                expected, then=AFTER_SEARCH)), strict=True))
    out = {}
    for kind in tunable:
        candidates = {name: _val(r) for (k, name), r in records.items() if k == kind.name}
        out[kind.name] = Searched(chosen=min(candidates, key=candidates.get),
                                  candidates={name: finite(v) for name, v in candidates.items()},
                                  seconds={name: r.seconds for (k, name), r in records.items() if k == kind.name})
    return out
