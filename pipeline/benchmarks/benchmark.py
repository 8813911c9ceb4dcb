"""The benchmark of one dataset (``run_dataset``), as its protocol (``pipeline.benchmarks.protocol``) says: the
search on val (``pipeline.benchmarks.search``), every kind's seeds at its chosen setting, each seed folder evaluated,
and ``results.json``: per learner, every seed's numbers, their median and spread, and the search that chose it.

Run folders are written under ``<out>/<dataset>/``; a run is found by its key (its kind, dataset, options and
code), so that an interrupted benchmark resumes where it stopped.
"""

from __future__ import annotations

import datetime
import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.benchmarks.protocol import DEFAULT_SETTING, Protocol
from pipeline.benchmarks.search import Job, Searched, countdown, finite, run_options, search, train_job
from pipeline.evaluation.cache import FLOORS, ROLLOUTS_DIR, run_source
from pipeline.evaluation.report import RESULTS_JSON
from pipeline.execution.local import Mapper, local_map, longest_first
from pipeline.execution.progress import Countdown
from pipeline.kinds import REGISTRY
from pipeline.records.results import (
    BENCHMARK_SCHEMA,
    BenchmarkModel,
    BenchmarkProtocol,
    BenchmarkResults,
    EvaluationResults,
    Spread,
    load,
)
from pipeline.records.run import RUN_JSON, Machine, RunRecord, read_run
from pipeline.runs.folder import discover_runs
from pipeline.runs.writer import finished

AFTER_SEEDS = "the seed folders' evaluation"  # what follows the seed runs, named in their progress lines


def train_seeds(data: Path, root: Path, protocol: Protocol, chosen: Mapping[str, str], *,
                priors: Mapping[str, str | None], mapper: Mapper = local_map,
                expected: Mapping[str, float] | None = None,
                progress: Callable[[str], None] | None = None) -> dict[str, list[RunRecord]]:
    """Every kind at its chosen setting from each seed into ``root/seed<k>/<kind>``, the kinds with the most
    ``expected`` seconds (their search run's, say) started first; a deterministic kind once, in every folder."""
    jobs = []
    for name, setting in chosen.items():
        kind = REGISTRY[name]
        for seed in range(1 if kind.deterministic else protocol.seeds):
            options = run_options(kind, protocol, setting=setting, seed=seed, epochs=protocol.epochs,
                               prior=priors[name])
            jobs.append(Job(data, root / f"seed{seed}" / name, name, options))
    cost = [(expected or {}).get(j.kind, 0.0) for j in jobs]
    records = longest_first(mapper, train_job, jobs, protocol.pool_size, cost,
                            countdown(progress, f"{Path(data).stem}: seed runs", jobs, cost, then=AFTER_SEEDS))
    out: dict[str, list[RunRecord]] = {name: [] for name in chosen}
    for j, r in zip(jobs, records, strict=True):
        out[j.kind].append(r)
    for name, runs in out.items():
        if REGISTRY[name].deterministic:  # the one run stands in every seed folder
            _copy_to_seeds(root, name, protocol.seeds)
            out[name] = runs * protocol.seeds
    return out


def _copy_to_seeds(root: Path, name: str, seeds: int) -> None:
    """seed0's run of a deterministic kind into every other seed folder that does not hold it (by its key)."""
    key = read_run(root / "seed0" / name).key
    for s in range(1, seeds):
        target = root / f"seed{s}" / name
        if finished(target, key) is None:
            shutil.rmtree(target, ignore_errors=True)  # nothing of an older run outlives the copy
            shutil.copytree(root / "seed0" / name, target, ignore=shutil.ignore_patterns(RUN_JSON))
            shutil.copy2(root / "seed0" / name / RUN_JSON, target / RUN_JSON)  # last: no copy looks finished early


def fit_priors(data: Path, root: Path, protocol: Protocol, *, mapper: Mapper = local_map) -> dict[str, str | None]:
    """Each kind's prior: a kind that fits the protocol's prior is fitted first (into ``root/seed0``), and every
    other kind that takes a prior starts from its fit; without one, from the prior itself."""
    kinds = protocol.kinds()
    fitters = [k for k in kinds if k.fits_prior and k.deterministic]
    priors: dict[str, str | None] = {k.name: protocol.prior if k.takes_prior else None for k in kinds}
    if not fitters:
        return priors
    jobs = [Job(data, root / "seed0" / k.name, k.name,
                run_options(k, protocol, setting=DEFAULT_SETTING, seed=0, epochs=protocol.epochs, prior=protocol.prior))
            for k in fitters]
    mapper(train_job, jobs, protocol.pool_size)
    fit = str(root / "seed0" / fitters[0].name)
    return {**priors, **{k.name: fit for k in kinds if k.takes_prior and not k.fits_prior}}


def evaluate_seeds(data: Path, root: Path, protocol: Protocol, *, mapper: Mapper = local_map,
                   progress: Callable[[str], None] | None = None) -> list[EvaluationResults]:
    """Every seed folder under ``root`` evaluated, each rollout made once (``pipeline.evaluation.cache``).

    The rollouts come first, one job per source: MuJoCo's floors and a deterministic kind's one run once for
    every folder, each other run in its own folder, all of them over the pool. Each folder's evaluation then
    reads them back. A folder evaluated since its runs were trained is not evaluated again.
    """
    say = progress or (lambda _: None)
    # The seed folders are judged by their numbers: no figures unless evaluate_kwargs asks for them.
    asked = {"horizons_s": protocol.horizons_s, "figures": False, **dict(protocol.evaluate_kwargs)}
    cache = root / ROLLOUTS_DIR
    folders = [root / f"seed{s}" for s in range(protocol.seeds)]
    stale = [f for f in folders if not _evaluated_since_trained(f)]
    jobs: list[tuple[Path, tuple[str, ...], Path, dict[str, Any]]] = []
    cost: list[float] = []  # MuJoCo's rollouts (the floors, a kind that rolls an MJCF) are the longest: first
    if stale:
        jobs.append((stale[0], (FLOORS,), cache, asked))
        cost.append(2.0)
    sources: set[str] = set()
    for f in stale:
        for run in discover_runs(f, REGISTRY).runs:
            source = run_source(run)
            if source not in sources:  # a copied run (a deterministic kind's) is rolled out once
                sources.add(source)
                jobs.append((f, (run.name,), cache, asked))
                cost.append(2.0 if REGISTRY[run.kind].takes_prior else 1.0)
    say(f"{data}: evaluating {len(folders)} seed folders: {len(jobs)} sources to roll out")
    longest_first(mapper, _keep_rollouts, jobs, protocol.pool_size, cost,
                  None if progress is None else Countdown(say, f"{Path(data).stem}: sources rolled out", cost,
                                                          then="each seed folder's evaluation from them"))
    return mapper(_evaluate_seed, [(f, {**asked, "cache": cache}) for f in folders], protocol.pool_size,
                  None if progress is None else Countdown(say, f"{Path(data).stem}: seed folders evaluated",
                                                          [0.0] * len(folders)))


def _keep_rollouts(args: tuple[Path, tuple[str, ...], Path, dict[str, Any]]) -> list[str]:
    import torch

    from pipeline.evaluation.evaluate import keep_rollouts

    torch.set_num_threads(1)  # as make evaluate: the same numbers under any load
    folder, sources, cache, kwargs = args
    return keep_rollouts(folder, sources, cache, **kwargs)


def _evaluate_seed(args: tuple[Path, dict[str, Any]]) -> EvaluationResults:
    import torch

    from pipeline.evaluation.evaluate import evaluate_runs

    torch.set_num_threads(1)  # as make evaluate: the same numbers under any load
    folder, kwargs = args
    path = folder / RESULTS_JSON
    if _evaluated_since_trained(folder):
        return load(path)
    return evaluate_runs(folder, **kwargs)


def _evaluated_since_trained(folder: Path) -> bool:
    """Whether the folder's results.json is newer than every run in it (each run writes run.json last): a run
    trained again since, such as one whose folder was removed to retrain it, makes the evaluation stale."""
    path = folder / RESULTS_JSON
    if not path.is_file():
        return False
    runs = [p.stat().st_mtime_ns for p in folder.glob(f"*/{RUN_JSON}")]
    return not runs or path.stat().st_mtime_ns > max(runs)


def _spread(values: Sequence[float | None]) -> Spread:
    """Over the seeds; None (a diverged seed) counts as inf, and a non-finite statistic is None."""
    v = np.array([np.inf if x is None else x for x in values], dtype=float)
    return Spread(values=tuple(finite(x) for x in v), median=finite(np.median(v)), min=finite(v.min()),
                  max=finite(v.max()), diverged=int((~np.isfinite(v)).sum()), n_finite=int(np.isfinite(v).sum()))


def _over_seeds(evaluations: Sequence[EvaluationResults], kind: str, metric: Callable[[Any], Any], *,
                always: bool = True) -> dict[str, dict[str, Spread]]:
    """{split: {horizon: spread over the seeds of each seed's median ``metric``}} where it applies; a seed
    folder that could not judge the kind's run (it failed) counts as diverged. A metric that only some kinds
    have (``always`` False) is left out where no seed could judge the run."""
    first = evaluations[0].splits
    labels = [h.label for h in next(iter(first.values())).horizons]
    out: dict[str, dict[str, Spread]] = {}
    for split in first:
        for label in labels:
            sources = [e.splits[split].models.get(kind) for e in evaluations]
            entries = [None if s is None else metric(s.horizons[label]) for s in sources]
            if any(s is not None and x is None for s, x in zip(sources, entries, strict=True)):
                continue  # the metric does not apply to this kind
            if not always and all(s is None for s in sources):
                continue
            out.setdefault(split, {})[label] = _spread([None if x is None else x.median for x in entries])
    return out


def aggregate(dataset: str, protocol: Protocol, searched: Mapping[str, Searched],
              seeds: Mapping[str, list[RunRecord]], evaluations: Sequence[EvaluationResults],
              seconds: float) -> BenchmarkResults:
    """The benchmark's results.json for one dataset (docs/results.md, "Benchmark")."""
    splits = list(evaluations[0].splits)
    models = {}
    for kind, records in seeds.items():
        identified = [e.identified[kind] for e in evaluations if kind in e.identified]
        models[kind] = BenchmarkModel(
            family=REGISTRY[kind].family, setting=searched[kind].chosen, search=searched[kind].candidates,
            steps=tuple(r.optimiser_steps for r in records), seconds=tuple(r.seconds for r in records),
            val_rollout_rmse=tuple(finite(r.best.val_rollout_rmse) for r in records),
            stopped=tuple(r.stopped for r in records),
            q_rmse=_over_seeds(evaluations, kind, lambda m: m.q_rmse),
            energy_error=_over_seeds(evaluations, kind, lambda m: m.energy_error),
            learned_energy_drift=_over_seeds(evaluations, kind, lambda m: m.learned_energy_drift,
                                             always=False) or None,
            identified_worst_pct=_spread([i.worst_separable_pct for i in identified]) if identified else None,
            search_stopped=dict(searched[kind].stopped) or None,
        )
    return BenchmarkResults(
        schema_version=BENCHMARK_SCHEMA, dataset=dataset, protocol=BenchmarkProtocol(**protocol.to_dict()),
        created_utc=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"), seconds=seconds,
        splits=tuple(splits), horizons=tuple(h.label for h in evaluations[0].splits[splits[0]].horizons),
        models=models, seed_results=tuple(str(Path(e.runs_dir) / RESULTS_JSON) for e in evaluations),
        machine=Machine.here())


def run_dataset(data: Path, out: Path, protocol: Protocol, *, progress: Callable[[str], None] | None = None,
                mapper: Mapper = local_map) -> BenchmarkResults:
    """The whole protocol on one dataset; writes and returns ``out/results.json``'s record.

    ``mapper`` runs each batch of runs and evaluations: the local process pool, or the Ray
    backend's (``pipeline.execution.distributed.ray_map``); the results are the same either way.
    """
    t0 = time.perf_counter()
    say = progress or (lambda _: None)
    kinds = protocol.kinds()
    priors = fit_priors(data, out, protocol, mapper=mapper)
    say(f"{data}: search for {', '.join(k.name for k in kinds)}")
    searched = search(data, out, protocol, kinds, priors=priors, mapper=mapper, progress=progress)
    say(f"{data}: {protocol.seeds} seeds at " + ", ".join(f"{k} {s.chosen}" for k, s in searched.items()))
    seeds = train_seeds(data, out, protocol, {k: s.chosen for k, s in searched.items()}, priors=priors,
                        mapper=mapper, expected={k: s.seconds.get(s.chosen, 0.0) for k, s in searched.items()},
                        progress=progress)
    evaluations = evaluate_seeds(data, out, protocol, mapper=mapper, progress=progress)
    record = aggregate(Path(data).stem, protocol, searched, seeds, evaluations, time.perf_counter() - t0)
    record.write(out / RESULTS_JSON)
    return record
