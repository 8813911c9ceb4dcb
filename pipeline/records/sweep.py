"""A data sweep's ``results.json`` (``make sweep``) as a typed record: per learner and training-set size, the
spread over seeds of each seed's median q RMSE at the reference horizon, the best plain learner at each
size, and the targets judged on it."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path

from pipeline.records.codec import Record, absent, read_json, write_json
from pipeline.records.results import BenchmarkProtocol, Spread, Target
from pipeline.records.run import Machine

SWEEP_SCHEMA = 1


@dataclasses.dataclass(frozen=True)
class SweepSize(Record):
    trajectories: int
    fraction: float
    results: str  # the benchmark's results.json at this size


@dataclasses.dataclass(frozen=True)
class Best(Record):
    """The best plain learner at one size: its name and median over seeds; None where none was benchmarked."""

    model: str | None
    q_rmse: float | None


@dataclasses.dataclass(frozen=True)
class SweepModel(Record):
    family: str
    q_rmse: Mapping[str, tuple[Spread, ...]]  # [split][size index]


@dataclasses.dataclass(frozen=True)
class SweepRecord(Record):
    """One dataset's sweep: ``benchmark/sweep/<dataset>/results.json``."""

    schema_version: int
    dataset: str
    horizon: str  # the label the q RMSE is taken at, e.g. "5s"
    created_utc: str
    seconds: float
    protocol: BenchmarkProtocol
    judged_on: tuple[str, ...]  # the sweep targets it is judged on
    train_trajectories_total: int
    sizes: tuple[SweepSize, ...]
    best_plain: Mapping[str, tuple[Best, ...]]  # [split][size index]
    models: Mapping[str, SweepModel]
    targets: tuple[Target, ...]
    machine: Machine | None = absent()  # what its seconds were measured on; absent from older records

    def median(self, kind: str, split: str, index: int) -> float | None:
        return self.models[kind].q_rmse[split][index].median

    def write(self, path: Path) -> None:
        write_json(self, path)


def load_sweep(path: Path) -> SweepRecord:
    """A sweep's results.json, refused in one line if it is not one."""
    raw = read_json(path, "sweep record")
    if not isinstance(raw, dict) or raw.get("schema_version") != SWEEP_SCHEMA or "sizes" not in raw:
        raise ValueError(f"{path}: not a sweep record (schema_version {SWEEP_SCHEMA} with sizes)")
    try:
        return SweepRecord.from_dict(raw)
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None
