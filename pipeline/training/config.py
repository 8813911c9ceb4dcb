"""A training run's configuration: every choice as data, recorded in run.json and the checkpoint.

``TrainConfig`` (frozen; ``None`` fields take the kind's own default from its class), the paper's
preset, and ``config``, which lays a preset under explicit overrides and records which.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from pipeline import learners
from pipeline.data.dataset import COORDINATES
from pipeline.training.checkpoint import DTYPES, upgrade_train_config

KINDS = tuple(learners.LEARNERS)
LOSSES = ("auto", "derivative", "next_state")
STOPS = ("best", "plateau")
INITS = ("random", "least_squares")
HOLDABLE = ("J", "K", "B", "k", "b")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One training run. Defaults are this project's; ``PRESETS['paper']`` is section IV-A."""

    kind: str = "structured"
    epochs: int = 30  # early stopping usually ends sooner
    steps_per_epoch: int = 100  # optimiser steps per epoch (0: one pass over every training sample);
    # 100 Hz records are highly redundant, so random minibatches beat full passes per second of CPU
    batch_size: int = 512  # minibatches: full-batch training of strongly actuated data diverges in rollout
    # Adam, cosine-decayed to lr_final. None takes the kind's own ``default_lr`` (on its class).
    lr: float | None = None
    lr_final: float = 1e-4
    weight_decay: float = 0.0  # the paper's 1e-4 only in its preset: it biases J, K, B estimates
    hidden: tuple[int, ...] = (128, 128)  # the same for every kind: structures are compared, not capacities
    activation: str = "tanh"
    loss: str = "auto"  # auto: the kind's own objective (next_state for nn, derivative for the others)
    # Multi-step loss over k records (0: off). Off by default: on the default finger data it cost 3x
    # the time and did not improve 1 s or 5 s rollouts of node (0.0143 vs 0.0125 rad, 30 epochs);
    # --rollout-steps 8 turns it on for every kind alike.
    rollout_steps: int = 0
    # A horizon curriculum: windows start at rollout_start records and double every
    # rollout_grow_every epochs up to rollout_steps (0: rollout_steps from the first epoch). Short
    # windows first keep the early, poorly trained model from diverging over long ones.
    rollout_start: int = 0
    rollout_grow_every: int = 5
    rollout_weight: float = 1.0
    rollout_batch: int = 128  # windows per rollout-loss step (Python overhead, not batch size, dominates)
    rollout_every: int = 4  # add the rollout loss every this many steps: it costs ~10 one-sample steps
    coordinates: str = "auto"  # auto: independent coordinates where the model has joint equalities
    constant_g: bool = False  # phnn, structured, physical: a trainable constant input map G, not an MLP of q
    # None takes the kind's own default (``Learner.default_options``, on its class), else off.
    # physical: "least_squares" starts J, K, B, k, b (and f) at a linear fit of its own equations to
    # the training split (learners.least_squares), "random" at 1 in scaled units.
    init: str | None = None
    constant_force: bool | None = None  # physical: a trainable constant generalised force (gravity)
    # physical: parameters held at their start (names among J, K, B, k, b): with the least-squares
    # start, the passive mechanics stay as the free responses identified them while G(q) is learned.
    hold: tuple[str, ...] | None = None
    quadratic_init: bool | None = None  # hnn, phnn, structured: the learned energy starts near a quadratic
    separable: bool | None = None  # hnn, phnn: H(q, p) = T(p) + V(q)
    integrator: str = "rk4"
    grad_clip: float = 10.0  # a single bad window must not throw the weights far
    patience: int = 8  # epochs without a better validation rollout before stopping
    # What "better" means: "best" (a new best 1 s validation rollout, the quick default), or
    # "plateau" (an exponential moving average of it, weight ``smoothing`` on the past, improving by
    # at least ``min_improvement``): a converged run, not one stopped at a noisy dip.
    stop: str = "best"
    smoothing: float = 0.7
    min_improvement: float = 0.01
    val_horizon_s: float = 1.0  # validation rollout horizon that selects the best checkpoint
    val_trajectories: int = 16  # validation rollouts per epoch (the first of the val split)
    val_every: int = 1  # validate (and maybe checkpoint) every this many epochs, and after the last
    tensorboard: bool = False  # also write the curves as TensorBoard events into <run>/tensorboard 
    paper_table: bool = False  # train on the dataset's (750, 4) paper table instead of the train split
    seed: int = 0
    device: str = "cpu"
    dtype: str = "float32"
    # torch's intra-op threads on the CPU. One makes a run the same on any machine under any load:
    # multi-threaded reductions split their sums by the threads they get, so a fresh clone's runs
    # differed from the README's under load. Parallel runs (make -j) use the cores instead.
    threads: int = 1
    divergence_factor: float = 1e4  # a loss this many times the first epoch's means divergence
    # The preset the values came from (``paper``), recorded so that the evaluation judges a run by
    # its protocol as stored in run.json, never by a folder name.
    preset: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"unknown learner {self.kind!r}: expected one of {KINDS}")
        cls = learners.LEARNERS[self.kind]
        if self.lr is None:
            object.__setattr__(self, "lr", cls.default_lr)
        for name in ("quadratic_init", "separable", "constant_force"):
            if getattr(self, name) is None:
                object.__setattr__(self, name, bool(cls.default_options.get(name, False)))
        if self.init is None:
            object.__setattr__(self, "init", cls.default_options.get("init", "random"))
        if self.hold is None:  # the kind's held parameters are those of its least-squares start only
            held = cls.default_options.get("hold", ()) if self.init == "least_squares" else ()
            object.__setattr__(self, "hold", tuple(held))
        object.__setattr__(self, "hold", tuple(self.hold))
        if not set(self.hold) <= set(HOLDABLE):
            raise ValueError(f"hold names physical parameters among {HOLDABLE}, got {list(self.hold)}")
        if self.init not in INITS:
            raise ValueError(f"unknown init {self.init!r}: expected one of {INITS}")
        if cls.family != "physical" and (self.init != "random" or self.constant_force or self.hold):
            raise ValueError(f"--init least_squares, --constant-force and --hold are the physical model's, "
                             f"not {self.kind}'s")
        if self.loss not in LOSSES:
            raise ValueError(f"unknown loss {self.loss!r}: expected one of {LOSSES}")
        if self.coordinates not in COORDINATES:
            raise ValueError(f"unknown coordinates {self.coordinates!r}: expected one of {COORDINATES}")
        if self.loss == "derivative" and not learners.LEARNERS[self.kind].has_vector_field:
            raise ValueError(f"{self.kind} has no vector field: it trains on next states (--loss next_state)")
        if self.stop not in STOPS:
            raise ValueError(f"unknown stop {self.stop!r}: expected one of {STOPS}")
        if not (0 <= self.smoothing < 1 and 0 <= self.min_improvement < 1):
            raise ValueError(f"smoothing and min_improvement must be in [0, 1), got {self.smoothing}, "
                             f"{self.min_improvement}")
        if self.dtype not in DTYPES:
            raise ValueError(f"dtype must be one of {tuple(DTYPES)}, got {self.dtype!r}")
        if self.preset is not None and self.preset not in PRESETS:
            raise ValueError(f"unknown preset {self.preset!r}: expected one of {sorted(PRESETS)}")
        for name in ("epochs", "batch_size", "rollout_batch", "rollout_every", "val_trajectories", "patience",
                     "val_every", "threads", "rollout_grow_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("lr", "val_horizon_s", "grad_clip", "divergence_factor"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if min(self.rollout_steps, self.rollout_weight, self.weight_decay, self.lr_final, self.steps_per_epoch,
               self.rollout_start) < 0:
            raise ValueError("rollout_steps, rollout_start, rollout_weight, weight_decay, lr_final and "
                             "steps_per_epoch must be >= 0")
        if self.rollout_start > self.rollout_steps:
            raise ValueError(f"rollout_start {self.rollout_start} must not exceed rollout_steps {self.rollout_steps}")

    def rollout_horizon(self, epoch: int) -> int:
        """Records per rollout-loss window in ``epoch`` (the curriculum; 0: no rollout loss)."""
        if not self.rollout_start:
            return self.rollout_steps
        return min(self.rollout_steps, self.rollout_start * 2 ** (epoch // self.rollout_grow_every))

    @property
    def objective(self) -> str:
        return learners.LEARNERS[self.kind].objective if self.loss == "auto" else self.loss

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["hidden"], out["hold"] = list(self.hidden), list(self.hold)
        return out

    @classmethod
    def from_dict(cls, raw: dict[str, Any]) -> TrainConfig:
        raw = upgrade_train_config(raw)
        raw["hidden"] = tuple(raw["hidden"])
        return cls(**raw)


# The paper's section IV-A: tanh MLPs, Adam, lr 1e-3, decay 1e-4, 300 epochs, batch 750, trained on
# the 750-row [q, p, q', p'] table, one-sample objectives only, no early stopping.
PRESETS: dict[str, dict[str, Any]] = {
    "paper": dict(epochs=300, steps_per_epoch=0, batch_size=750, lr=1e-3, lr_final=1e-3, weight_decay=1e-4,
                  activation="tanh", quadratic_init=False, separable=False,  # the paper's own networks
                  init="random", constant_force=False, hold=(),  # and its physical model, trained end to end
                  rollout_steps=0, paper_table=True, patience=10**6, grad_clip=1e6, val_every=10),
}


def config(kind: str, *, preset: str | None = None, **overrides: Any) -> TrainConfig:
    """A run's config: the preset's values (if any) under ``overrides``, with the preset recorded."""
    if preset is not None and preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}: expected one of {sorted(PRESETS)}")
    return TrainConfig(kind=kind, preset=preset, **{**PRESETS.get(preset, {}), **overrides})
