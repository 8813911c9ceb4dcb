"""Evaluation of every trained run in a runs folder against the MuJoCo ground truth.

``evaluate_runs`` is the one entry point. It resolves the folder once (``RunsFolder``: its runs, their
dataset and coordinates, each run's model loaded through its kind), has it roll every model and MuJoCo's
floors out from each held-out trajectory's start under its controls, compares them split by split
(``pipeline.evaluation.compare``), judges the targets (``pipeline.evaluation.targets``) and writes
``results.json`` (its record, ``pipeline.records.results.EvaluationResults``; docs/results.md),
``results.md`` (``pipeline.evaluation.report``) and ``figures/*.png`` (``pipeline.evaluation.drawn``).

Conventions of ``results.json``: times in s, angles in rad, momenta in N m s (hinges); a summary
is ``{median, mean, q25, q75, iqr, diverged, n}`` over trajectories; ``null`` stands for a
non-finite number (a diverged rollout counts as infinitely wrong), and a missing key means the
metric does not apply.
"""

from __future__ import annotations

import collections
import dataclasses
import datetime
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from pipeline.data.dataset import TRUTH_NONE
from pipeline.evaluation.cache import FLOORS, RolloutCache
from pipeline.evaluation.compare import Compared, Rolled, SplitInputs, compare_split, roll_out, split_inputs
from pipeline.evaluation.drawn import FIGURES_DIR, drawn, write_figures
from pipeline.evaluation.identification import parameter_comparison
from pipeline.evaluation.metrics import ENERGY_FLOOR
from pipeline.evaluation.report import RESULTS_JSON, RESULTS_MD, results_markdown
from pipeline.evaluation.targets import (
    JUDGED_SPLITS,
    PAPER_TARGET_RATIO,
    REFERENCE_HORIZON_S,
    TARGET_RATIO,
    target_horizons,
    targets,
)
from pipeline.files import atomic_write_text
from pipeline.kinds import REGISTRY, open_runs
from pipeline.learners.least_squares import noise_sigma
from pipeline.options import option
from pipeline.records.results import (
    EVALUATION_SCHEMA,
    DatasetInfo,
    EvaluationProtocol,
    EvaluationResults,
    Identified,
    ModelInfo,
)
from pipeline.runs import estimate
from pipeline.runs.folder import Run, RunsFolder
from pipeline.runs.options import EXACT, OBSERVED
from pipeline.sim.excitation import EXCITATIONS
from pipeline.sim.floors import FROM_ESTIMATE, FROM_SMOOTHER, PERTURBATION
from pipeline.sim.plan import SPLITS

FLOOR_SECONDS = "floors"  # rollout_seconds' entry for MuJoCo's floors, beside one per run


@dataclasses.dataclass(frozen=True)
class EvaluationConfig:
    """What an evaluation is asked: its horizons, splits, and which trajectories of them.

    Every field is a flag of ``pipeline evaluate`` (``pipeline.options``), recorded in results.json's protocol
    (``figures``: in its list of the figures drawn).
    """

    # The paper's 1 s and 5 s, and a long one that shows how errors grow.
    horizons_s: tuple[float, ...] = option((1.0, 5.0, 20.0), help="rollout horizons (s), clipped to the "
                                                                   "trajectories; the targets' are added",
                                           flag="horizons")
    splits: tuple[str, ...] = option(JUDGED_SPLITS, help=f"dataset splits, each evaluated separately, among "
                                                         f"{', '.join(SPLITS)}")
    excitation: tuple[str, ...] | None = option(None, help="only trajectories of these excitation kinds, e.g. "
                                                           "free,free_velocity (default: all)")
    max_trajectories: int | None = option(None, help="at most this many trajectories per split, the first selected "
                                                     "(default: all)")
    # The benchmark's seed folders are judged by their numbers alone, and drawing is a large part of an evaluation.
    figures: bool = option(True, help="draw figures/*.png beside results.json")

    def __post_init__(self) -> None:
        horizons, splits, excitation = self.horizons_s, self.splits, self.excitation
        if not horizons or any(not (isinstance(h, int | float) and math.isfinite(h) and h > 0) for h in horizons):
            raise ValueError(f"horizons must be positive numbers of seconds, got {list(horizons)}")
        if not splits or any(s not in SPLITS for s in splits):
            raise ValueError(f"splits must be among {SPLITS}, got {list(splits)}")
        if excitation is not None:
            unknown = [k for k in excitation if k not in EXCITATIONS]
            if not excitation or unknown:
                raise ValueError(f"unknown excitation kind(s) {unknown or list(excitation)}: "
                                 f"expected some of {EXCITATIONS}")
        m = self.max_trajectories
        if m is not None and (not isinstance(m, int) or m < 1):
            raise ValueError(f"max_trajectories must be a positive integer, got {m!r}")


def select_trajectories(kinds: Sequence[str], excitation: Sequence[str] | None, max_trajectories: int | None,
                        split: str) -> np.ndarray:
    """Indices of the trajectories whose excitation kind is in ``excitation`` (all if None), the first ``max``.

    Raises:
        ValueError: no trajectory of those kinds.
    """
    idx = [i for i, k in enumerate(kinds) if excitation is None or k in excitation]
    if not idx:
        have = dict(collections.Counter(kinds))
        raise ValueError(f"split {split!r} has no trajectories of excitation {list(excitation or [])}: it has {have}")
    return np.array(idx[:max_trajectories] if max_trajectories else idx, dtype=int)


def evaluate_runs(runs_dir: Path, *, models: list[str] | None = None, device: str = "cpu",
                  cache: Path | None = None, **options) -> EvaluationResults:
    """Evaluates every run of a runs folder on held-out trajectories and writes the report.

    Every model is rolled out from each selected trajectory's start under its controls, once over the
    longest horizon (shorter horizons are prefixes of it), next to MuJoCo's floors from the same starts
    (another integrator and a perturbed start; from observations, MuJoCo from the same estimate).

    Args:
        runs_dir: folder whose subfolders are run folders (``checkpoint.pt`` and ``run.json``).
        models: only these run folders (by name); default all.
        device: torch device of the learners.
        cache: a folder of rollouts (``pipeline.evaluation.cache``): each model's and the floors' are read
            from it where kept, and kept there once made.
        options: ``EvaluationConfig`` fields (horizons_s, splits, excitation, max_trajectories). The
            horizons the targets need (``targets.target_horizons``: 5 s, 10 s under the paper preset,
            the whole trajectory on conservative data) are added when missing.

    Returns:
        The record of ``runs_dir/results.json`` (also written, with ``results.md`` and
        ``runs_dir/figures/*.png``).

    Raises:
        ValueError: bad arguments, no runs, unknown model folders, runs of different datasets, or
            a dataset that cannot be found or has changed (one-line messages).
    """
    t_start = time.perf_counter()
    runs_dir = Path(runs_dir)
    cfg = _config(options)
    with open_runs(runs_dir, models=models, device=device) as folder:
        record = _evaluate(folder, cfg, None if cache is None else RolloutCache(cache))
    # The targets are judged on the record, exactly what results.json holds, as results.md is written from it.
    record = dataclasses.replace(record, seconds=time.perf_counter() - t_start)
    record = dataclasses.replace(record, targets=tuple(targets(record)))
    record.write(runs_dir / RESULTS_JSON)
    atomic_write_text(runs_dir / RESULTS_MD, results_markdown(record))
    return record


def keep_rollouts(runs_dir: Path, sources: Sequence[str], cache: Path, *, device: str = "cpu",
                  **options) -> list[str]:
    """Rolls only ``sources`` of a runs folder (run names, and ``cache.FLOORS``) into ``cache``, as
    ``evaluate_runs`` with the same options would, so that an evaluation of the folder later reads them back.

    Returns the sources that were found in the folder (a run it leaves out has no rollout).
    """
    cfg = _config(options)
    with open_runs(Path(runs_dir), device=device) as folder:
        found = [s for s in sources if s == FLOORS or s in folder.models]
        if found:
            roll_out(folder, _inputs(folder, cfg, _protocol(folder, cfg)), RolloutCache(cache), sources=found)
    return found


def _config(options: Mapping) -> EvaluationConfig:
    return EvaluationConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in options.items()})


def _model_info(run: Run) -> ModelInfo:
    rec = run.record
    best = rec.best.val_rollout_rmse
    return ModelInfo(kind=run.kind, family=REGISTRY[run.kind].family, preset=rec.preset, best_epoch=rec.best.epoch,
                     best_val_rollout_rmse=best if math.isfinite(best) else None, stopped=rec.stopped,
                     epochs=len(rec.history), train_seconds=rec.seconds, paper_table=rec.paper_table)


def _protocol(folder: RunsFolder, cfg: EvaluationConfig) -> EvaluationProtocol:
    """The protocol as recorded: the runs' training preset (run.json), the dataset's own config, what was asked."""
    paper = all(r.record.preset == "paper" for r in folder.runs)
    return EvaluationProtocol(
        paper=paper, paper_reason="every run trained with --preset paper" if paper else "",
        conservative=folder.conservative, splits=cfg.splits, excitation=cfg.excitation,
        max_trajectories=cfg.max_trajectories, horizons_requested_s=cfg.horizons_s,
        reference_horizon_s=REFERENCE_HORIZON_S, target_ratio=TARGET_RATIO, paper_target_ratio=PAPER_TARGET_RATIO,
        perturbation=PERTURBATION, energy_floor=ENERGY_FLOOR, observations=OBSERVED if folder.observed else EXACT,
        start_record=folder.start_record, start_estimator=estimate.PREFIX_FIT if folder.observed else None,
        prefix_s=estimate.PREFIX_S if folder.observed else None)


def _identified(folder: RunsFolder) -> dict[str, Identified]:
    independent = list(folder.ds.attrs["independent_joints"])
    if folder.observed:  # from q alone, J, K, B and G are known only up to one common scale
        return {}
    return {run.name: parameter_comparison(run.record.identified, folder.mj, independent, folder.constraint_matrix)
            for run in folder.runs if run.record.identified is not None}


def _dataset_info(folder: RunsFolder) -> DatasetInfo:
    ds, trained_on = folder.ds, folder.runs[0].record.dataset  # the same file: its sha256 was checked on opening
    attrs = ds.attrs
    return DatasetInfo(path=str(ds.path), sha256=trained_on.sha256, model_name=trained_on.model_name,
                       coordinates=folder.coordinates.keys(), dt=ds.dt, record_every=int(attrs["record_every"]),
                       integrator=str(attrs["integrator"]), joints=folder.coordinates.joints,
                       all_joints=tuple(attrs["joint_names"]), independent_joints=tuple(attrs["independent_joints"]),
                       truth=TRUTH_NONE if ds.observation_only else None)


def _rollout_seconds(rolled: Mapping[str, Rolled]) -> dict[str, float]:
    seconds: dict[str, float] = collections.defaultdict(float)
    for r in rolled.values():
        for name, prediction in r.predictions.items():
            seconds[name] += prediction.seconds
        seconds[FLOOR_SECONDS] += r.floor_seconds
    return dict(seconds)


def _inputs(folder: RunsFolder, cfg: EvaluationConfig, protocol: EvaluationProtocol) -> list[SplitInputs]:
    """Each asked split's selected trajectories and horizons (the targets' added, by ``protocol``), every selection
    checked before any work."""
    ds, splits = folder.ds, cfg.splits
    missing = [s for s in splits if s not in ds.splits]
    if missing:
        raise ValueError(f"dataset {ds.path} has no split(s) {missing}: it has {list(ds.splits)}")
    selected = {split: select_trajectories(folder.excitation_kinds(split), cfg.excitation, cfg.max_trajectories,
                                           split) for split in splits}
    extra = target_horizons(paper=protocol.paper, conservative=protocol.conservative,
                            duration_s=folder.duration(splits[0]))
    return [split_inputs(folder, split, indices, cfg.horizons_s, extra) for split, indices in selected.items()]


def _evaluate(folder: RunsFolder, cfg: EvaluationConfig, cache: RolloutCache | None) -> EvaluationResults:
    """``evaluate_runs`` once its folder is resolved: the record (its targets still to judge), figures written."""
    protocol = _protocol(folder, cfg)
    inputs = _inputs(folder, cfg, protocol)
    rolled = roll_out(folder, inputs, cache)
    compared: dict[str, Compared] = {inp.split: compare_split(folder, inp, rolled[inp.split]) for inp in inputs}
    identified = _identified(folder)
    joints = folder.coordinates.joints
    figures = write_figures(folder.path / FIGURES_DIR, folder.runs,
                            {s: drawn(c, joints, folder.dt, REFERENCE_HORIZON_S) for s, c in compared.items()},
                            identified, joints) if cfg.figures else []
    return EvaluationResults(
        schema_version=EVALUATION_SCHEMA, runs_dir=str(folder.path),
        created_utc=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"), dataset=_dataset_info(folder),
        protocol=protocol, models={r.name: _model_info(r) for r in folder.runs},
        splits={s: c.record for s, c in compared.items()}, rollout_seconds=_rollout_seconds(rolled),
        identified=identified, notes=tuple(_notes(folder, compared, protocol, identified)),
        targets=(), figures=tuple(figures), seconds=0.0, skipped=dict(folder.skipped) or None)


def _logged_note(folder: RunsFolder, compared: Mapping[str, Compared]) -> str:
    """What a file of recorded logs is judged against, with the sensors' noise that every error includes."""
    q_key = folder.coordinates.keys()[0]
    observed = np.concatenate([c.motion.inputs.arrays[q_key] for c in compared.values()])
    sigma = noise_sigma(observed)
    noise = ", ".join(f"{j} {s:.2g}" for j, s in zip(folder.coordinates.joints, sigma, strict=True))
    return (f"recorded logs (truth: none): every model starts at record {folder.start_record}, the end of a "
            f"{estimate.PREFIX_S:g} s observed prefix, from the state it fits to the prefix's observed angles (the "
            f"same prefix for every model), and is judged against the observed q from there, so that every q error "
            f"includes the sensors' noise, estimated at {noise} rad (the robust spread of the observed angles' third "
            f"differences); p is MuJoCo's M(q) q' at the observed q and the smoother's q'; no MuJoCo floor is "
            f"reported: the file's MJCF is the user's model, not the finger's truth.")


def _notes(folder: RunsFolder, compared: Mapping[str, Compared], protocol: EvaluationProtocol,
           identified: Mapping[str, Identified]) -> list[str]:
    notes = [f"left out {name}: {why}." for name, why in folder.skipped.items()]
    if folder.ds.observation_only:
        notes.append(_logged_note(folder, compared))
    elif folder.observed:
        notes.append(f"trained on observed angles: every rollout starts at record {folder.start_record}, the end of "
                     f"a {estimate.PREFIX_S:g} s observed prefix, from the state each model estimates by fitting its "
                     f"own rollout to the prefix's observed angles, and is judged against the exact q from there; "
                     f"the floor {FROM_ESTIMATE} is MuJoCo with the same estimator, {FROM_SMOOTHER} MuJoCo from the "
                     f"smoother's estimate at that record; learned momenta are MuJoCo's M(q) times the rate of the "
                     f"predicted q.")
    for split, c in compared.items():
        for h in c.record.horizons:
            if h.clipped:
                notes.append(f"{split}: the {h.requested_s:g} s horizon is clipped to the trajectories' "
                             f"{h.seconds:g} s.")
    if protocol.paper and protocol.excitation is None:
        notes.append("paper protocol without an excitation filter: the paper evaluates free responses "
                     "(--excitation free,free_velocity).")
    if folder.coordinates.reduced:
        notes.append("errors are in the independent coordinates (q_ind, p_ind) the runs learned; energies map them "
                     "to the full joints through the joint equalities.")
    if identified and folder.coordinates.reduced:
        notes.append("identified parameters of dependent joints are reported but not separately identifiable in "
                     "reduced coordinates (only A^T X A is).")
    notes.append(f"relative energy error divides by max(|H|, {ENERGY_FLOOR:g} x the trajectory's peak |H|).")
    return notes
