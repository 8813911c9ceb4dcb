"""A run's ``run.json`` as a typed record (``RunRecord``), read and written here alone, with its upgrades.

A run folder (``runs/<dataset>/<learner>/``) holds ``run.json`` beside its checkpoint, written last, so
its presence means the run finished. It records what the run was given (its kind's config, the
dataset it read), how it went (every epoch, the best one, why it stopped) and what it found (a
physical model's identified parameters, a fitted MJCF's parameters with their intervals). Older
records are upgraded as they are read (``upgrade_train_config``, the coordinate system inferred from
the arrays read where it was not yet recorded).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pipeline.files import atomic_write_text
from pipeline.records.codec import Record, absent, read_json

RUN_JSON = "run.json"  # config, provenance, history, metrics; written last
STATES = ("momentum", "velocity")  # a learner's second coordinate: p (or p_ind), or q' (or q'_ind)
OBSERVATION_MODES = ("exact", "q")  # what a run is given: the simulator's states and rates, or observed q and controls


COMPLETED = "completed"  # a run's ``stopped`` when it took every step of its budget: the cap, not a plateau


@dataclasses.dataclass(frozen=True)
class Machine(Record):
    """What a time or a number was measured on (``pipeline.codepaths.machine``): the CPU's model and maker, the
    machine's cores, and the MKL branch the products ran on (``own``: MKL's choice for that CPU)."""

    cpu: str
    vendor: str
    cores: int
    mkl_branch: str

    @classmethod
    def here(cls) -> Machine:
        from pipeline.codepaths import machine

        return cls(**machine())

    def describe(self) -> str:
        """"AMD EPYC, 2 cores": the line beside a time in the docs."""
        return f"{self.cpu}, {self.cores} cores"


@dataclasses.dataclass(frozen=True)
class LrCandidate(Record):
    """One learning rate a search tried (``pipeline.training.tuning``)."""

    lr: float
    val_rollout_rmse: float | None  # its best validation rollout over the epochs it trained; None: diverged
    epochs: int  # the epochs it trained
    stopped: str  # completed, pruned at epoch k, or diverged


@dataclasses.dataclass(frozen=True)
class LrSearch(Record):
    """How ``--lr auto`` chose the run's learning rate: every candidate, the winner, the budget and its time."""

    candidates: tuple[LrCandidate, ...]
    chosen: float
    epochs: int  # each candidate's budget; the pruner stopped the losers sooner
    seconds: float


@dataclasses.dataclass(frozen=True)
class Coordinates(Record):
    """A learner's coordinate system in a dataset, as data: which arrays hold it and what its columns are.

    Attributes:
        system: ``independent`` (the joints no equality determines: q_ind and the reduced momentum
            p_ind) or ``full`` (every joint: q, p = M q').
        joints: the names of its columns.
    """

    system: str
    joints: tuple[str, ...]

    @property
    def reduced(self) -> bool:
        return self.system == "independent"

    def keys(self, state: str = "momentum") -> tuple[str, str, str, str]:
        """The arrays of (q, s, q', s'): s is the momentum (p, p_ind) or the velocity (q', q'_ind)."""
        if state not in STATES:
            raise ValueError(f"unknown state {state!r}: expected one of {STATES}")
        suffix = "_ind" if self.reduced else ""
        if state == "velocity":
            return f"q{suffix}", f"qdot{suffix}", f"qdot{suffix}", f"qacc{suffix}"
        return f"q{suffix}", f"p{suffix}", f"qdot{suffix}", f"pdot{suffix}"


@dataclasses.dataclass(frozen=True)
class TrainedOn(Record):
    """The dataset a run read, as ``Dataset.provenance`` gives it, with the arrays it read and their coordinates."""

    path: str
    sha256: str
    schema_version: int
    model_name: str
    model_sha256: str
    dt: float
    coordinates: tuple[str, ...]  # the arrays read: (q, s, q', s'), or the observed (q_obs, ctrl_obs)
    # Absent from records written before they were recorded.
    record_every: int | None = absent()
    integrator: str | None = absent()
    created_utc: str | None = absent()
    coordinate_system: Coordinates | None = absent()

    @property
    def system(self) -> str:
        """``independent`` or ``full``; an older record's is independent where it read ``q_ind``."""
        if self.coordinate_system is not None:
            return self.coordinate_system.system
        return "independent" if self.coordinates[0] == "q_ind" else "full"


@dataclasses.dataclass(frozen=True)
class Epoch(Record):
    """One epoch of training (a fit's iteration: its objective alone)."""

    epoch: int
    train_loss: float
    seconds: float | None = absent()
    lr: float | None = absent()
    train_rollout_loss: float | None = absent()  # epochs with a multi-step loss
    train_continuity: float | None = absent()  # free window starts: the epoch's mean continuity term
    val_loss: float | None = absent()  # validated epochs
    val_rollout_rmse: float | None = absent()


@dataclasses.dataclass(frozen=True)
class Best(Record):
    """The checkpointed epoch: the best validation rollout (inf while none was finite)."""

    epoch: int  # -1 while no epoch was validated
    val_rollout_rmse: float
    val_loss: float | None = absent()

    @property
    def finite(self) -> bool:
        """Whether any validation rollout was finite, so that a checkpoint holds a model worth judging."""
        return self.epoch >= 0 and math.isfinite(self.val_rollout_rmse)


@dataclasses.dataclass(frozen=True)
class Init(Record):
    """How a run's parameters started: ``init`` resolved against its training split.

    Attributes:
        init: the start used (``random``, ``least_squares`` or ``prior``; ``auto`` resolves to one of them).
        hold: the parameters held at that start.
        reason: why it is not the one asked for (``auto`` started at random, say), or None.
    """

    init: str
    hold: tuple[str, ...]
    reason: str | None = None


@dataclasses.dataclass(frozen=True)
class PriorSource(Record):
    """The prior MJCF a run fitted or stepped (``pipeline.runs.prior``): what was given and its text's sha256.

    Attributes:
        path: the MJCF file or run folder given, None for the dataset's own model.
        source: ``dataset``, ``file`` or ``run`` (a MuJoCo-backed run folder's fit).
        sha256: of its MJCF text.
    """

    path: str | None
    source: str
    sha256: str


@dataclasses.dataclass(frozen=True)
class FreeStarts(Record):
    """Where a run's free window starts ended (``--window-starts free``), with its last weights, over every
    window of ``every`` records that ends at the next start.

    Attributes:
        nodes: free starts in the table (training trajectories times starts per trajectory).
        every: records between consecutive starts (the longest window).
        continuity: the continuity term over those windows: the mean square, in state scales, of the state a
            window reaches at the next start against that start.
        continuity_q_rms: its q part, in rad.
        moved_q_rms: how far the starts' q moved from the smoothing differentiator's estimate (rad, RMS).
        moved_qdot_rms: and their q' (rad/s, RMS).
    """

    nodes: int
    every: int
    continuity: float
    continuity_q_rms: float
    moved_q_rms: float
    moved_qdot_rms: float


@dataclasses.dataclass(frozen=True)
class FittedParameter(Record):
    """One fitted value of an MJCF: ``element`` (joint, tendon or actuator) ``of`` ``attribute``."""

    name: str
    element: str
    of: str
    attribute: str
    prior: float
    value: float
    interval: float  # the 95 % half-width (inf where the data says nothing)
    flags: tuple[str, ...]
    correlated_with: tuple[str, ...]
    # Which entry of the attribute's MjSpec vector it is (a springlength's lo 0 and hi 1; a stiffness', damping's or
    # gear's value 0); absent for a scalar and in records written before it was recorded.
    entry: int | None = absent()


@dataclasses.dataclass(frozen=True)
class HeldParameter(Record):
    """A parameter the data cannot tell apart from others, held at the prior's value, and why."""

    name: str
    value: float
    reason: str


@dataclasses.dataclass(frozen=True)
class Fit(Record):
    """What fitting an MJCF found: every parameter with its interval, what was held, the solver's account."""

    parameters: tuple[FittedParameter, ...]
    held: tuple[HeldParameter, ...]
    trajectories: int
    observations: str
    iterations: int
    status: str  # the solver's own words: "norm(dx) < tol.", "maximum iterations reached.", ...
    converged: bool
    rms_residual: float  # rad: the fitted model's q against the observed q, over every fitted record
    seconds: float


@dataclasses.dataclass(frozen=True)
class RunRecord(Record):
    """``run.json``: one finished run.

    ``train_config`` and ``learner_config`` are the kind's own configs as their ``to_dict`` gives them (the
    kind reads them back); the properties below are what every reader of a run asks of them.
    """

    train_config: Mapping[str, Any]
    learner_config: Mapping[str, Any]
    dataset: TrainedOn
    history: tuple[Epoch, ...]
    best: Best
    stopped: str  # why it stopped: completed, early stop, plateau, diverged, a fit's solver status
    seconds: float
    final: Epoch | None
    code_paths: Mapping[str, str | None] | None = absent()  # None: the library chose by CPU
    machine: Machine | None = absent()  # absent from records written before it was recorded
    lr_search: LrSearch | None = absent()  # --lr auto: the search that chose the learning rate
    start: Init | None = absent()
    torch: str | None = absent()
    mujoco: str | None = absent()
    identified: Mapping[str, Any] | None = absent()  # the physical family's parameters (G a matrix)
    fit: Fit | None = absent()  # a fitted MJCF's
    free_starts: FreeStarts | None = absent()  # a run from free window starts
    prior: PriorSource | None = absent()  # a kind that fits or steps a prior MJCF: which one
    # The run's identity (``pipeline.runs.writer.run_key``): its dataset, resolved options, seed and code; a run
    # needed again with the same key is the same run (absent from records written before it was recorded).
    key: str | None = absent()

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str | None = None) -> RunRecord:
        d = dict(d)
        if isinstance(d.get("train_config"), Mapping):
            d["train_config"] = upgrade_train_config(d["train_config"])
        return super().from_dict(d, where)

    @property
    def kind(self) -> str:
        return self.train_config["kind"]

    @property
    def observations(self) -> str:
        """``exact`` or ``q``: what the run was given."""
        return self.train_config["observations"]

    @property
    def coordinate_system(self) -> str:
        return self.dataset.system

    @property
    def preset(self) -> str | None:
        """The training preset (``paper``); older records say it by ``paper_table``."""
        if self.train_config.get("preset") is not None:
            return self.train_config["preset"]
        return "paper" if self.train_config.get("paper_table") else None

    @property
    def paper_table(self) -> bool:
        return bool(self.train_config.get("paper_table"))

    @property
    def val_horizon_s(self) -> float:
        return self.train_config["val_horizon_s"]

    @property
    def optimiser_steps(self) -> int:
        """Optimiser steps the run took; a fit's, its solver's iterations (one history entry each)."""
        return len(self.history) * self.train_config.get("steps_per_epoch", 1)

    def write(self, run_dir: Path) -> None:
        """Writes ``run_dir/run.json`` atomically; it is written last, so its presence means the run finished."""
        atomic_write_text(Path(run_dir) / RUN_JSON, json.dumps(self.to_dict(), indent=1))


def read_run(run_dir: Path) -> RunRecord:
    """``run_dir/run.json`` as its record.

    Raises:
        ValueError: a file that is not JSON or not a run record (one line naming it).
    """
    path = Path(run_dir) / RUN_JSON
    raw = read_json(path, "run record")
    try:
        return RunRecord.from_dict(raw)
    except ValueError as err:
        raise ValueError(f"{path}: not a run record ({err})") from None


def upgrade_train_config(raw: Mapping[str, Any]) -> dict[str, Any]:
    """A stored ``train_config`` in the current form, as far as every kind's has one: older runs stored the
    physical model as ``kind: structured`` with ``physical: true`` (the kind ``physical`` now), and were all
    trained on exact labels. A kind's own options are its config's to upgrade (``TrainConfig.from_dict``)."""
    out = dict(raw)
    if out.pop("physical", False):
        out["kind"] = "physical"
    out.setdefault("observations", OBSERVATION_MODES[0])
    return out
