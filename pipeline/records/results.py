"""results.json as typed records: an evaluation's (``EvaluationResults``) and a benchmark's (``BenchmarkResults``).

JSON stays at the edge: ``load`` and ``from_dict`` read a file's content into frozen records,
``to_dict`` and ``write`` give it back exactly (``to_dict(from_dict(d)) == d``). The layouts are
documented in docs/results.md. A non-finite number is ``null`` in JSON and None here (a diverged
rollout counts as infinitely wrong); a field that is None by default with ``absent`` metadata is a
key the file leaves out (a metric that does not apply). Files of an older schema version are
upgraded as they are read (``_UPGRADES``), each step written out below.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pipeline.records.codec import Record, absent, encode, expect, write_json
from pipeline.records.run import Machine

EVALUATION_SCHEMA = 2  # 2: every target records its measure
BENCHMARK_SCHEMA = 2  # 2: the protocol records the target sets the dataset is judged on (judged_on)


# ----------------------------------------------------------------------------- an evaluation


@dataclasses.dataclass(frozen=True)
class Horizon(Record):
    """A prediction horizon: ``steps`` records of ``dt`` after the initial state."""

    label: str  # the requested value, e.g. "5s"
    requested_s: float
    steps: int
    seconds: float  # steps * dt, after clipping
    clipped: bool  # the trajectories are shorter than requested
    for_targets: bool  # added because a target needs it, not requested


@dataclasses.dataclass(frozen=True)
class Summary(Record):
    """A metric over trajectories (``metrics.summarize``); None is a non-finite value."""

    median: float | None
    mean: float | None
    q25: float | None
    q75: float | None
    iqr: float | None
    diverged: int
    n: int


@dataclasses.dataclass(frozen=True)
class HorizonMetrics(Record):
    """Every metric of one source (a model, a floor) over one horizon."""

    q_rmse: Summary
    q_rmse_joints: Mapping[str, Summary]
    q_mae: Summary
    q_mae_joints: Mapping[str, Summary]
    p_rmse: Summary
    p_rmse_joints: Mapping[str, Summary]
    p_mae: Summary
    p_mae_joints: Mapping[str, Summary]
    energy_error: Summary
    power_residual: Summary | None = absent()  # horizons of 2 steps or more
    learned_energy_drift: Summary | None = absent()  # models with their own H


@dataclasses.dataclass(frozen=True)
class OneStep(Record):
    """Eq. 11's terms: the RMSE of the predicted q' and p' over their standard deviation."""

    qdot: float | None
    pdot: float | None


@dataclasses.dataclass(frozen=True)
class Source(Record):
    """A learned model or a MuJoCo floor on one split: its metrics by horizon label."""

    horizons: Mapping[str, HorizonMetrics]
    one_step: OneStep | None = absent()  # models with a vector field


@dataclasses.dataclass(frozen=True)
class TruthHorizon(Record):
    power_residual: Summary | None = absent()


@dataclasses.dataclass(frozen=True)
class Truth(Record):
    horizons: Mapping[str, TruthHorizon]


@dataclasses.dataclass(frozen=True)
class Growth(Record):
    """Per source, the median over trajectories of the RMSE over records 1..k, at k = ``seconds`` / dt."""

    seconds: tuple[float, ...]
    q_rmse: Mapping[str, tuple[float | None, ...]]
    p_rmse: Mapping[str, tuple[float | None, ...]]


@dataclasses.dataclass(frozen=True)
class EnergySeries(Record):
    """Per source, the median relative energy error at the instants ``seconds``."""

    seconds: tuple[float, ...]
    median: Mapping[str, tuple[float | None, ...]]


@dataclasses.dataclass(frozen=True)
class SplitResults(Record):
    """One evaluated split."""

    trajectories: int
    indices: tuple[int, ...]
    excitation: Mapping[str, int]
    records: int
    duration_s: float
    horizons: tuple[Horizon, ...]
    energy_mapping_mismatch: float | None
    truth: Truth
    models: Mapping[str, Source]
    floors: Mapping[str, Source]
    growth: Growth
    energy_error_series: EnergySeries

    def horizon(self, label: str) -> Horizon | None:
        return next((h for h in self.horizons if h.label == label), None)


@dataclasses.dataclass(frozen=True)
class DatasetInfo(Record):
    path: str
    sha256: str
    model_name: str
    coordinates: tuple[str, ...]  # q, p, q', p' as the runs learned them
    dt: float
    record_every: int
    integrator: str
    joints: tuple[str, ...]
    all_joints: tuple[str, ...]
    independent_joints: tuple[str, ...]
    # "none" for recorded logs (the dataset's truth attribute): judged against the observed q; absent when simulated.
    truth: str | None = absent()


@dataclasses.dataclass(frozen=True)
class EvaluationProtocol(Record):
    """How the folder is judged (from run.json and the dataset) and what was asked."""

    paper: bool
    paper_reason: str
    conservative: bool
    splits: tuple[str, ...]
    excitation: tuple[str, ...] | None
    max_trajectories: int | None
    horizons_requested_s: tuple[float, ...]
    reference_horizon_s: float
    target_ratio: float
    paper_target_ratio: float
    perturbation: float
    energy_floor: float
    # exact, or q: rollouts from the state estimated at start_record from observed angles (absent before)
    observations: str | None = absent()
    start_record: int | None = absent()
    # from observations: how each model's and the floor mujoco_from_estimate's start is estimated (absent before)
    start_estimator: str | None = absent()
    prefix_s: float | None = absent()


@dataclasses.dataclass(frozen=True)
class ModelInfo(Record):
    """A run folder's learner and its training, from run.json."""

    kind: str
    family: str
    preset: str | None
    best_epoch: int
    best_val_rollout_rmse: float | None
    stopped: str
    epochs: int
    train_seconds: float
    paper_table: bool


@dataclasses.dataclass(frozen=True)
class ParameterRow(Record):
    parameter: str
    element: str
    unit: str
    true: float
    identified: float
    error_pct: float | None
    dependent: bool  # identifiable only in combination (A^T X A)


@dataclasses.dataclass(frozen=True)
class ReducedErrors(Record):
    """Relative Frobenius errors (%) of A^T M A, A^T K A, A^T D A."""

    M: float
    K: float
    D: float


@dataclasses.dataclass(frozen=True)
class Identified(Record):
    parameters: tuple[ParameterRow, ...]
    reduced: ReducedErrors

    @property
    def worst_separable_pct(self) -> float | None:
        """The largest |error| of a separately identifiable parameter; None if there is none."""
        return max((abs(r.error_pct) for r in self.parameters if r.error_pct is not None and not r.dependent),
                   default=None)


@dataclasses.dataclass(frozen=True)
class Target(Record):
    """One target: a measured value against a threshold (``pipeline.evaluation.targets`` judges them).

    In JSON a target is flat: ``{name, split, threshold, measure, **details, <measure> | reason, status}``.

    Attributes:
        name: which target.
        split: the split it is judged on.
        threshold: the largest value that meets it.
        measure: the key its value has in JSON (``ratio``, ``energy_error``).
        value: the measured value; None when it is not finite (a diverged rollout).
        reason: why it could not be evaluated, or None.
        details: what the report shows beside it (models, horizons, the compared values).
    """

    name: str
    split: str
    threshold: float
    measure: str
    value: float | None = None
    reason: str | None = None
    details: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def status(self) -> str:
        """``MET`` when the value is finite and at most the threshold, ``MISSED`` otherwise, and
        ``NOT EVALUATED`` when there was nothing to measure."""
        if self.reason is not None:
            return "NOT EVALUATED"
        return "MET" if self.value is not None and self.value <= self.threshold else "MISSED"

    def to_dict(self) -> dict[str, Any]:
        out = {"name": self.name, "split": self.split, "threshold": self.threshold, "measure": self.measure,
               **encode(dict(self.details))}
        if self.reason is not None:
            out["reason"] = self.reason
        else:
            out[self.measure] = self.value
        out["status"] = self.status
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "Target") -> Target:
        rest = dict(expect(dict, d, where))
        missing = [k for k in ("name", "split", "threshold", "measure", "status") if k not in rest]
        reason = rest.pop("reason", None)
        if reason is None and "measure" in rest and rest["measure"] not in rest:
            missing.append(rest["measure"])  # the measured value
        if missing:
            raise ValueError(f"{where} lacks {', '.join(map(repr, missing))}")
        name, split, threshold, measure, status = (rest.pop(k) for k in ("name", "split", "threshold", "measure",
                                                                         "status"))
        target = cls(name, split, threshold, measure, None if reason is not None else rest.pop(measure), reason, rest)
        if target.status != status:
            raise ValueError(f"{where}: status {status!r} does not follow from its value ({target.status})")
        return target


@dataclasses.dataclass(frozen=True)
class EvaluationResults(Record):
    """A runs folder's evaluation (``pipeline.evaluation.evaluate``): ``runs/<folder>/results.json``."""

    schema_version: int
    runs_dir: str
    created_utc: str
    dataset: DatasetInfo
    protocol: EvaluationProtocol
    models: Mapping[str, ModelInfo]
    splits: Mapping[str, SplitResults]
    rollout_seconds: Mapping[str, float]
    identified: Mapping[str, Identified]
    notes: tuple[str, ...]
    targets: tuple[Target, ...]
    figures: tuple[str, ...]
    seconds: float
    skipped: Mapping[str, str] | None = absent()  # run folders it holds but cannot judge, each with why

    def write(self, path: Path) -> None:
        write_json(self, path)


# ----------------------------------------------------------------------------- a benchmark


@dataclasses.dataclass(frozen=True)
class Spread(Record):
    """One number over the seeds (each seed's median over trajectories); None is non-finite."""

    values: tuple[float | None, ...]
    median: float | None
    min: float | None
    max: float | None
    diverged: int
    n_finite: int


@dataclasses.dataclass(frozen=True)
class BenchmarkProtocol(Record):
    """The benchmark's ``Protocol`` as recorded (``pipeline.benchmarks.protocol.Protocol.to_dict``), field for field."""

    learners: tuple[str, ...]
    seeds: int
    lr_factors: tuple[float, ...]
    rollout_steps: int
    search_epochs: int
    epochs: int
    steps_per_epoch: int
    patience: int
    horizons_s: tuple[float, ...]
    evaluate_kwargs: Mapping[str, Any]
    overrides: Mapping[str, Mapping[str, Any]]
    workers: int
    judged_on: tuple[str, ...]  # the target sets (``targets.BENCHMARK_TARGET_SETS``) this dataset is judged on
    train_trajectories: int | None = absent()  # of the train split (0: all); absent from older records
    observations: str | None = absent()  # exact or q (TrainConfig.observations); absent from older records
    prior: str | None = absent()  # the MJCF the kinds that take a prior fit or start from; absent without one
    settings: Mapping[str, str] | None = absent()  # the kinds' settings chosen elsewhere, not searched; absent if none
    search: str | None = absent()  # grid or halving; absent: grid
    halving_min_epochs: int | None = absent()  # halving's first rung; absent under grid

    @property
    def max_steps(self) -> int:
        """Each seed's step cap: the budget a run that never plateaus ends on."""
        return self.epochs * self.steps_per_epoch


@dataclasses.dataclass(frozen=True)
class BenchmarkModel(Record):
    """One learner on one dataset: its search, its seeds' runs and their results."""

    family: str
    setting: str  # the chosen one, e.g. lr3x_roll0
    search: Mapping[str, float | None]  # every candidate's best 1 s validation rollout q RMSE
    steps: tuple[int, ...]  # per seed
    seconds: tuple[float, ...]
    val_rollout_rmse: tuple[float | None, ...]
    stopped: tuple[str, ...]
    q_rmse: Mapping[str, Mapping[str, Spread]]  # [split][horizon label]
    energy_error: Mapping[str, Mapping[str, Spread]]
    learned_energy_drift: Mapping[str, Mapping[str, Spread]] | None = absent()  # models with their own H
    identified_worst_pct: Spread | None = absent()  # the physical family
    search_stopped: Mapping[str, str] | None = absent()  # halving: why each candidate stopped (pruned at epoch k)


@dataclasses.dataclass(frozen=True)
class BenchmarkResults(Record):
    """One dataset's benchmark (``pipeline.benchmarks.protocol``): ``benchmark/<dataset>/results.json``."""

    schema_version: int
    dataset: str
    protocol: BenchmarkProtocol
    created_utc: str
    seconds: float
    splits: tuple[str, ...]
    horizons: tuple[str, ...]  # labels, increasing
    models: Mapping[str, BenchmarkModel]
    seed_results: tuple[str, ...]  # each seed folder's results.json
    machine: Machine | None = absent()  # what its seconds were measured on; absent from older records

    def write(self, path: Path) -> None:
        write_json(self, path)


# ----------------------------------------------------------------------------- files and older layouts


def is_benchmark(d: Mapping[str, Any]) -> bool:
    """Whether a results.json's content is a benchmark's rather than one evaluation's."""
    return "seed_results" in d


def from_dict(d: Mapping[str, Any]) -> EvaluationResults | BenchmarkResults:
    """The record of a results.json's content, either kind, upgraded from an older schema version.

    Raises:
        ValueError: an unknown schema version, or content that does not match its layout.
    """
    kind = "benchmark" if is_benchmark(expect(dict, d, "results")) else "evaluation"
    cls, current = {"benchmark": (BenchmarkResults, BENCHMARK_SCHEMA),
                    "evaluation": (EvaluationResults, EVALUATION_SCHEMA)}[kind]
    version = d.get("schema_version")
    while version != current:
        if (kind, version) not in _UPGRADES:
            raise ValueError(f"{kind} results: schema_version must be at most {current}, got {version!r}")
        d = _UPGRADES[(kind, version)](d)
        version = d["schema_version"]
    return cls.from_dict(d)


def load(path: Path) -> EvaluationResults | BenchmarkResults:
    """A results.json file as its record (see ``from_dict``)."""
    try:
        return from_dict(json.loads(Path(path).read_text()))
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None


# Schema 1 had no measure on its targets: each of its three targets had one.
V1_TARGET_MEASURES = {"hamiltonian_vs_plain": "ratio", "paper_hamiltonian_vs_nn": "ratio",
                      "hnn_energy_conservation": "energy_error"}
# Schema 1 recorded no target sets: its judging chose them by dataset name, as listed here (a
# dataset of any other name was judged on none). A file of schema 1 loads with the same sets.
V1_JUDGED_ON = {"finger": ("vs_plain",), "hand": ("vs_plain", "identified"), "joint_conservative": ("hnn_energy",),
                "finger_conservative": ("hnn_energy",), "mass_spring_conservative": ("hnn_energy_vs_plain",)}


def _evaluation_v1(d: Mapping[str, Any]) -> dict[str, Any]:
    unknown = [t.get("name") for t in d.get("targets", ()) if t.get("name") not in V1_TARGET_MEASURES]
    if unknown:
        raise ValueError(f"schema 1 has no target(s) {unknown}: it has {list(V1_TARGET_MEASURES)}")
    targets = [{"name": t["name"], "split": t["split"], "threshold": t["threshold"],
                "measure": V1_TARGET_MEASURES[t["name"]], **t} for t in d.get("targets", ())]
    return {**d, "schema_version": 2, "targets": targets}


def _benchmark_v1(d: Mapping[str, Any]) -> dict[str, Any]:
    protocol = {**d["protocol"], "judged_on": list(V1_JUDGED_ON.get(d["dataset"], ()))}
    return {**d, "schema_version": 2, "protocol": protocol}


_UPGRADES = {("evaluation", 1): _evaluation_v1, ("benchmark", 1): _benchmark_v1}
