"""The options every kind of run shares, declared once: what it is given, its seed, its threads, how it is validated,
where its windows start, and its prior.

Each kind's config (``TrainConfig``, ``SysidConfig``, ``ResidualConfig``) is a ``RunOptions``: it inherits these
fields, so that each is one flag of ``pipeline train`` with one default, and adds its own. A kind uses some of the
shared options and not others (a fitted MJCF has no training windows, a torch learner no prior); what it does not
use is named by the kind (``Kind.unused``), and a run asked for one of those is refused. Where kinds differ in a
default, the field is ``None`` here, "the kind's own", and the kind's config resolves it from data the kind declares.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from pipeline.data.schema import CTRL_OBS, Q_OBS
from pipeline.options import option
from pipeline.records.run import OBSERVATION_MODES

EXACT, OBSERVED = OBSERVATION_MODES  # the simulator's states and rates; the observed angles and controls alone
# Where each training window from observations starts: the smoothing differentiator's estimate at a random
# record, or a free start per fixed record fitted with the weights (pipeline/training/shooting.py).
SMOOTHED, FREE = WINDOW_STARTS = ("smoothed", "free")
# Validation, for every kind that trains or fits: the first trajectories of the val split, each rolled out this
# long, choose the checkpoint.
VAL_TRAJECTORIES = 16
VAL_HORIZON_S = 1.0
FREE_START_LR = 1e-3  # the free starts' learning rate, in units of the state's scale
ALL_CORES = 0  # rollout threads: one per core


@dataclasses.dataclass(frozen=True)
class RunOptions:
    """What every kind of run is configured by (a flag of ``pipeline train`` each, recorded in run.json)."""

    # What a real finger gives: noisy angles and the commanded controls (the dataset's observation arrays).
    observations: str = option(EXACT, help="exact: the simulator's states and rates; q: the observed angles and "
                                            "controls only", choices=OBSERVATION_MODES)
    seed: int = option(0, help="of the weights, the minibatches and the windows")
    # Multi-threaded reductions split their sums by the threads they get, so under load the same command gave
    # different weights; parallel runs (make -j) use the cores instead.
    threads: int = option(1, help="torch intra-op threads (1: the same result under any load)")
    # MuJoCo's rollouts give the same states on any number of threads.
    rollout_threads: int = option(ALL_CORES, help="MuJoCo rollout threads (0: one per core)")
    val_trajectories: int = option(VAL_TRAJECTORIES, help="validation rollouts (the first of the val split)")
    val_horizon_s: float = option(VAL_HORIZON_S, help="validation rollout horizon (s) that selects the best "
                                                      "checkpoint")
    # The plan draws each trajectory's excitation at random, so the first k are a random subset, and the subsets of
    # a data-efficiency sweep are nested.
    train_trajectories: int | None = option(None, help="train on the first this many trajectories of the train "
                                                       "split (0: all; default: the kind's own)")
    # The smoother's q' error dominates short windows: from free starts, fitted beside the weights, the output error
    # judges the model, not the estimate (docs/observations.md).
    window_starts: str | None = option(None, help="--observations q: where each training window starts: smoothed, "
                                                  "the smoothing differentiator's estimate; free, a parameter per "
                                                  "start fitted with the weights and tied to the next start by "
                                                  "--continuity-weight (multiple shooting) (default: the kind's own)",
                                       choices=WINDOW_STARTS)
    continuity_weight: float = option(1.0, help="free window starts: weight of the continuity term (the state a "
                                                "window reaches at the next start against that start) against the "
                                                "output error")
    start_lr: float | None = option(None, help="free window starts: Adam's learning rate of the starts, in units of "
                                               f"the state's scale, decayed with the weights' (default: "
                                               f"{FREE_START_LR:g})")
    # The MJCF a kind fits or steps (a file, or a MuJoCo-backed run folder's fit); None: the dataset's own.
    prior: str | None = option(None, help="the MJCF fitted, or rolled out under a correction: an MJCF file or a "
                                          "MuJoCo-backed run folder, e.g. a sysid fit (default: the dataset's own)")

    def __post_init__(self) -> None:
        if self.prior is not None:
            object.__setattr__(self, "prior", str(self.prior))  # a path, as run.json records it
        if self.observations not in OBSERVATION_MODES:
            raise ValueError(f"unknown observations {self.observations!r}: expected one of {OBSERVATION_MODES}")
        if self.window_starts is not None and self.window_starts not in WINDOW_STARTS:
            raise ValueError(f"unknown window_starts {self.window_starts!r}: expected one of {WINDOW_STARTS}")
        if self.observations != OBSERVED and self.window_starts is not None:
            raise ValueError(f"--window-starts {self.window_starts} is --observations q's: on exact labels every "
                             f"window starts at its recorded state")
        for name in ("threads", "val_trajectories"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.rollout_threads < 0 or (self.train_trajectories is not None and self.train_trajectories < 0):
            raise ValueError(f"rollout_threads and train_trajectories must be >= 0, got {self.rollout_threads} and "
                             f"{self.train_trajectories}")
        if not self.val_horizon_s > 0:
            raise ValueError(f"val_horizon_s must be positive, got {self.val_horizon_s}")
        if not (math.isfinite(self.continuity_weight) and self.continuity_weight >= 0):
            raise ValueError(f"continuity_weight must be a finite number >= 0, got {self.continuity_weight}")
        if self.start_lr is not None and not self.start_lr > 0:
            raise ValueError(f"start_lr must be positive, got {self.start_lr}")

    def to_dict(self) -> dict[str, Any]:
        """The config as run.json records it: every field, its tuples as the lists JSON reads back."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @property
    def observed(self) -> bool:
        """Whether the run is given the observed angles alone."""
        return self.observations == OBSERVED

    @property
    def reads(self) -> list[str]:
        """The dataset arrays a run of these options is trained on: the observed angles and controls, or the exact
        q, q' and controls."""
        return [Q_OBS, CTRL_OBS] if self.observed else ["q", "qdot", "ctrl"]

    @property
    def free_starts(self) -> bool:
        """Whether its windows start from free starts, fitted beside the model."""
        return self.window_starts == FREE

    @property
    def start_learning_rate(self) -> float:
        return FREE_START_LR if self.start_lr is None else self.start_lr


SHARED = frozenset(f.name for f in dataclasses.fields(RunOptions))
