"""``make profile``'s record (docs/speed/profile.json): every learner's training step timed and profiled per
model and objective, and ``torch.compile``'s step and compile times, with the machine and load they were
measured under. docs/speed.md's profile block is generated from it."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path

from pipeline.records.codec import Record, read_json, write_json
from pipeline.records.run import Machine

PROFILE_SCHEMA = 1
# A benchmark run on exact labels (pipeline/benchmarks/protocol.py's budget and TrainConfig's rollout_every):
# at most 4,000 optimiser steps, each with the one-sample loss and every 4th with the multi-step loss too.
RUN_STEPS, MULTI_STEP_EVERY = 4000, 4


@dataclasses.dataclass(frozen=True)
class Op(Record):
    name: str  # an aten operator, without its namespace
    share: float  # of the step's time, in its own code (self time)
    calls: float  # per step


@dataclasses.dataclass(frozen=True)
class StepProfile(Record):
    kind: str
    objective: str  # one_sample or multi_step
    seconds: float  # per step, measured without the profiler
    phases: Mapping[str, float]  # the share of the profiled step in its forward, backward and optimizer ranges
    top: tuple[Op, ...]  # the operators with the largest self time, largest first


@dataclasses.dataclass(frozen=True)
class ModelProfile(Record):
    model: str
    n: int  # independent coordinates
    m: int  # controls
    steps: tuple[StepProfile, ...]


@dataclasses.dataclass(frozen=True)
class CompilePayoff(Record):
    """One kind's steps eager and through ``torch.compile``, and what compiling them costs."""

    kind: str
    eager_s: Mapping[str, float]  # per step, by objective
    compiled_s: Mapping[str, float]
    cold_s: float  # both objectives' first compiled steps, less their eager time, with an empty inductor cache
    warm_s: float  # the same with the cache the cold process left
    loss_change: float  # the largest relative difference of a compiled step's loss from the eager one's

    def run_seconds(self, side: str) -> float:
        """A benchmark run's step time on ``side`` (eager or compiled): RUN_STEPS one-sample steps, every
        MULTI_STEP_EVERY-th with the multi-step loss too."""
        s = self.eager_s if side == "eager" else self.compiled_s
        return RUN_STEPS * s["one_sample"] + RUN_STEPS / MULTI_STEP_EVERY * s["multi_step"]

    @property
    def saved_per_run(self) -> float:
        return self.run_seconds("eager") - self.run_seconds("compiled")


@dataclasses.dataclass(frozen=True)
class ProfileRecord(Record):
    schema_version: int
    created_utc: str
    machine: Machine
    load: str  # the machine's load when it started, as make bench states it
    threads: int  # torch threads of every step
    models: tuple[ModelProfile, ...]
    compile_model: str | None  # the model torch.compile was measured on; None: not measured
    compiled: tuple[CompilePayoff, ...]

    def write(self, path: Path) -> None:
        write_json(self, path)


def load_profile(path: Path) -> ProfileRecord:
    """A profile.json, refused in one line if it is not one."""
    raw = read_json(path, "profile record")
    if not isinstance(raw, dict) or raw.get("schema_version") != PROFILE_SCHEMA or "models" not in raw:
        raise ValueError(f"{path}: not a profile record (schema_version {PROFILE_SCHEMA} with models)")
    try:
        return ProfileRecord.from_dict(raw)
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None
