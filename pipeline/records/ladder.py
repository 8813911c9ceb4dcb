"""The knowledge ladder's ``ladder.json`` (``make ladder``) as a typed record: every learner's cell per data
condition and split, MuJoCo's floor from the estimated state, the sysid fits and the targets.

Schema 1 (written before the record had a version) judged its targets in its own form (``what``, ``value``,
statuses ``NOT RUN`` and ``DIVERGED``); it is upgraded as it is read into ``results.Target``'s, the one
place that says what MET means: a learner not in the ladder is not evaluated, one with no number misses.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pipeline.records.codec import Record, absent, read_json, write_json
from pipeline.records.results import BenchmarkProtocol, Target
from pipeline.records.run import Machine

LADDER_SCHEMA = 2  # 2: targets as results.Target, a version


@dataclasses.dataclass(frozen=True)
class Condition(Record):
    """A column: which dataset (the nominal model's or the plant's) and what its learners observe."""

    name: str
    label: str
    dataset: str  # nominal or plant
    observations: str  # exact or q
    # Where every torch learner's training windows start (the ablation's smoothed columns); None: each kind's
    # default (free from observations). Absent before.
    window_starts: str | None = absent()
    # Options only this column trains with, per kind; the column runs those kinds alone (the plant's structure
    # declared to sysid). Absent before.
    declared: Mapping[str, Mapping[str, Any]] | None = absent()

    @property
    def ablation(self) -> bool:
        """One of the ablation's columns (its window starts fixed), shown in its own block."""
        return self.window_starts is not None


@dataclasses.dataclass(frozen=True)
class Rung(Record):
    given: str  # what the learners of this rung are given
    learners: tuple[str, ...]


@dataclasses.dataclass(frozen=True)
class Cell(Record):
    """A learner's median over seeds and their range, and the ratio to the best plain learner's median."""

    median: float | None
    min: float | None
    max: float | None
    ratio: float | None


@dataclasses.dataclass(frozen=True)
class Fitted(Record):
    stopped: str  # the fit's solver status
    seconds: float


@dataclasses.dataclass(frozen=True)
class Seconds(Record):
    """The wall time of the ladder's command, per condition and in all."""

    conditions: Mapping[str, float]
    total: float
    # It found runs finished by an earlier, interrupted command: its time leaves theirs out (absent before)
    resumed: bool | None = absent()


@dataclasses.dataclass(frozen=True)
class LadderRecord(Record):
    """``benchmark/ladder/ladder.json``."""

    schema_version: int
    created_utc: str
    conditions: tuple[Condition, ...]
    datasets: Mapping[str, str]
    prior: str
    rungs: tuple[Rung, ...]
    protocol: BenchmarkProtocol
    sysid: Mapping[str, Any]  # the sysid rung's config
    horizon: str
    cells: Mapping[str, Mapping[str, Mapping[str, Cell | None]]]  # [condition][split][learner]
    floors: Mapping[str, Mapping[str, float | None]]  # [condition][split]: MuJoCo with the models' start estimator
    sysid_parameter_errors_pct: Mapping[str, float]
    sysid_fits: Mapping[str, Fitted]  # [condition]
    seconds: Seconds
    targets: tuple[Target, ...]
    # [condition][split]: MuJoCo from the smoother's estimate at the judged start (absent before)
    smoother_floors: Mapping[str, Mapping[str, float | None]] | None = absent()
    # What every cell is judged against: the exact truth, or, on recorded logs, the observed q (absent before)
    reference: str | None = absent()
    machine: Machine | None = absent()  # what its seconds were measured on; absent from older records

    def cell(self, condition: str, split: str, kind: str) -> Cell | None:
        return self.cells[condition][split].get(kind)

    def write(self, path: Path) -> None:
        write_json(self, path)


def load_ladder(path: Path) -> LadderRecord:
    """A ladder.json, upgraded from an older schema, refused in one line if it is not one."""
    raw = read_json(path, "ladder record")
    if not isinstance(raw, dict) or "cells" not in raw:
        raise ValueError(f"{path}: not a ladder record (no cells)")
    try:
        if raw.get("schema_version", 1) == 1:
            raw = _v1(raw)
        if raw["schema_version"] != LADDER_SCHEMA:
            raise ValueError(f"schema_version must be at most {LADDER_SCHEMA}, got {raw['schema_version']!r}")
        return LadderRecord.from_dict(raw)
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None


def _v1(d: Mapping[str, Any]) -> dict[str, Any]:
    """Schema 1's targets (``name (split)``, ``what``, ``value``, its own statuses) as ``Target``'s."""
    targets = []
    for t in d["targets"]:
        named = re.fullmatch(r"(.*) \((\w+)\)", t["name"])
        name, split = (named.group(1), named.group(2)) if named else (t["name"], "train")
        details = {"what": t["what"]}
        if t["status"] == "NOT RUN":
            target = Target(name, split, t["threshold"], "value", reason="not in the ladder", details=details)
        else:
            target = Target(name, split, t["threshold"], "value", value=t["value"], details=details)
        targets.append(target.to_dict())
    return {"schema_version": LADDER_SCHEMA, **d, "targets": targets}
