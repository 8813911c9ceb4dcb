"""``make profile``'s record (docs/speed/profile.json): every learner's training step timed and profiled per
model and objective, and ``torch.compile``'s step and compile times, with the machine and load they were
measured under. docs/speed.md's profile block is generated from it."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path

from pipeline.records.codec import Record, read_json, write_json
from pipeline.records.run import Machine

PROFILE_SCHEMA = 2


@dataclasses.dataclass(frozen=True)
class Op(Record):
    name: str  # an aten operator, without its namespace
    share: float  # of the step's time, in its own code (self time)
    calls: float  # per step


@dataclasses.dataclass(frozen=True)
class StepProfile(Record):
    kind: str
    objective: str  # one_sample or multi_step
    seconds: float  # per step, measured without the profiler: the best of ``rounds``
    # Per step in each round, in round order. A model's rounds interleave its steps (every step once per round),
    # so the ratio of two steps within one round shares the round's load: ``StepProfile.ratios``.
    rounds: tuple[float, ...]
    phases: Mapping[str, float]  # the share of the profiled step in its forward, backward and optimizer ranges
    top: tuple[Op, ...]  # the operators with the largest self time, largest first

    def ratios(self, reference: StepProfile) -> tuple[float, ...]:
        """This step's time over ``reference``'s, round by round."""
        if len(self.rounds) != len(reference.rounds):
            raise ValueError(f"{self.kind} and {reference.kind} were timed in {len(self.rounds)} and "
                             f"{len(reference.rounds)} rounds: not the same rounds")
        return tuple(s / r for s, r in zip(self.rounds, reference.rounds, strict=True))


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
    cold_s: float  # both objectives' first compiled steps less an eager step each, with an empty inductor cache
    warm_s: float  # the same with the cache the cold process left
    loss_change: float  # the largest relative difference of a compiled step's loss from the eager one's


@dataclasses.dataclass(frozen=True)
class RunBudget(Record):
    """A benchmark run on exact labels at its longest, as the compile verdict counts it: ``steps`` optimiser
    steps, each with the one-sample loss and one in ``multi_step_every`` with the multi-step loss too. A run
    stops sooner on a plateau, and a chosen setting without the multi-step loss saves only on its one-sample
    steps: the saving is at most this."""

    steps: int
    multi_step_every: int

    def saved(self, payoff: CompilePayoff) -> float:
        """The most seconds a run's steps save compiled."""
        def run(s: Mapping[str, float]) -> float:
            return self.steps * s["one_sample"] + self.steps / self.multi_step_every * s["multi_step"]

        return run(payoff.eager_s) - run(payoff.compiled_s)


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
    run: RunBudget  # what the compile verdict counts a benchmark run as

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
