"""A training run's configuration: every choice as data, recorded in run.json and the checkpoint.

``TrainConfig`` (frozen; ``None`` fields take the kind's own default from its class), the paper's
preset, and ``config``, which lays a preset under explicit overrides and records which. The options every
kind of run shares (what it observes, its seed, its validation, its window starts) are ``RunOptions``' own,
which ``TrainConfig`` is.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

from pipeline import learners
from pipeline.data.dataset import COORDINATES
from pipeline.learners import ACTIVATION_NAMES, INTEGRATORS
from pipeline.options import option
from pipeline.records.run import upgrade_train_config
from pipeline.runs.checkpoint import DTYPES
from pipeline.runs.options import FREE, FREE_START_LR, OBSERVED, SMOOTHED, RunOptions

LOSSES = ("auto", "derivative", "next_state")
STOPS = ("best", "plateau")
INITS = ("auto", "random", "least_squares")
HOLDABLE = learners.PASSIVE
# The multi-step setting from observations, where it is the whole objective: windows of 32 records (about a
# third of a second), grown from 8. From 1 mrad noise a window of 2 records says almost nothing of the
# acceleration (dt^2/2 q'' is far below the noise), and free starts join the longest windows into one
# trajectory (docs/observations.md).
OBSERVED_ROLLOUT = (32, 8)
AUTO = "auto"  # --lr auto: the learning rate a search on val chooses (pipeline.training.tuning)
# The same for every torch learner: structures are compared, not capacities.
HIDDEN = (128, 128)
# The structural options, each used by the learners whose class names it (``Learner.options``).
STRUCTURAL = ("constant_g", "init", "constant_force", "hold", "quadratic_init", "separable")


@dataclasses.dataclass(frozen=True)
class TrainConfig(RunOptions):
    """One training run of a torch learner. Defaults are this project's; ``PRESETS['paper']`` is section IV-A.

    Every field is a flag of ``pipeline train`` (``pipeline.options``), recorded in run.json.
    """

    # --learner; the default (the first registered) only for the configs that never train (a budget's defaults).
    kind: str = option(next(iter(learners.LEARNERS)), help="the learner", choices=tuple(learners.LEARNERS), cli=False)
    epochs: int = option(30, help="training epochs at most")  # early stopping usually ends sooner
    # 100 Hz records are highly redundant, so random minibatches beat full passes per second of CPU.
    steps_per_epoch: int = option(100, help="optimiser steps per epoch (0: one pass over every training sample)")
    # Minibatches: full-batch training of strongly actuated data diverges in rollout.
    batch_size: int = option(512, help="samples per optimiser step")
    lr: float | Literal["auto"] | None = option(
        None, help="Adam's learning rate, cosine-decayed to --lr-final; auto: chosen on val by a search that stops "
                   "losers early (pipeline/training/tuning.py) (default: the kind's own)")
    lr_final: float = option(1e-4, help="the learning rate at the end of the schedule")
    # The paper's 1e-4 only in its preset: decay biases the physical model's J, K, B estimates.
    weight_decay: float = option(0.0, help="Adam's weight decay")
    hidden: tuple[int, ...] | None = option(None, help="hidden-layer widths of every MLP, e.g. 128,128 (default: the "
                                                       "kind's own)")
    activation: str = option("tanh", help="the MLPs' activation (smooth: Hamiltonian models differentiate twice)",
                             choices=ACTIVATION_NAMES)
    loss: str = option("auto", help="the one-sample objective; auto: the kind's own (next states, or derivatives "
                                    "for a kind with a vector field)", choices=LOSSES)
    # Off on exact labels: it costs several one-sample steps per step, and the benchmark's search decides
    # per kind whether it pays; --rollout-steps K turns it on for every kind alike. From observations it is
    # the whole objective, so it is on, at the setting docs/observations.md recommends (OBSERVED_ROLLOUT).
    rollout_steps: int | None = option(None, help="multi-step loss over this many records (0: off; default: off on "
                                                  f"exact labels, {OBSERVED_ROLLOUT[0]} with --observations q)")
    # Short windows first keep the early, poorly trained model from diverging over long ones.
    rollout_start: int | None = option(None, help="curriculum: the first window length, doubled every "
                                                  "--rollout-grow-every epochs up to --rollout-steps (0: off; "
                                                  f"default: off, {OBSERVED_ROLLOUT[1]} with --observations q and "
                                                  "no --rollout-steps)")
    rollout_grow_every: int = option(5, help="epochs between doublings of the curriculum's window")
    rollout_weight: float = option(1.0, help="weight of the multi-step loss against the one-sample loss")
    # Python's per-step overhead, not the batch size, dominates a rollout loss step.
    rollout_batch: int = option(128, help="windows per multi-step loss step")
    rollout_every: int = option(4, help="add the multi-step loss every this many optimiser steps")
    coordinates: str = option("auto", help="auto: independent coordinates where the model has joint equalities",
                              choices=COORDINATES)
    constant_g: bool = option(False, help="a trainable constant input map G, not an MLP G(q)")
    # None below takes the kind's own default (``Learner.default_options``, on its class), else off.
    init: str | None = option(None, help="least_squares fits J, K, B, k, b (and f) to the training split first, "
                                         "random starts them at 1 in scaled units, auto takes least_squares where "
                                         "the split has free responses enough and random otherwise (default: the "
                                         "kind's own)", choices=INITS)
    # A mechanism's gravity about its operating range, which the springs alone cannot hold.
    constant_force: bool | None = option(None, help="a trainable constant generalised force (default: the kind's "
                                                    "own)")
    # With the least-squares start, the passive mechanics stay as the free responses identified them
    # while G(q) is learned.
    hold: tuple[str, ...] | None = option(None, help="physical parameters held at their start, among J,K,B,k,b "
                                                     "('' for none; default: the kind's own)")
    quadratic_init: bool | None = option(None, help="the learned energy starts near a quadratic (default: the "
                                                    "kind's own)")
    separable: bool | None = option(None, help="H(q, p) = T(p) + V(q) (default: the kind's own)")
    integrator: str = option("rk4", help="of the learned field in rollouts and the multi-step loss "
                                         "(midpoint: implicit midpoint, symplectic)", choices=INTEGRATORS)
    grad_clip: float = option(10.0, help="gradient norm clip")  # a single bad window must not throw the weights far
    patience: int = option(8, help="epochs without a better validation rollout before stopping")
    # "best" is the quick default; "plateau" waits for a converged run, not one stopped at a noisy dip.
    stop: str = option("best", help="best: stop when no new best validation rollout for --patience epochs; "
                                    "plateau: when its moving average stops improving by --min-improvement",
                       choices=STOPS)
    smoothing: float = option(0.7, help="plateau: the moving average's weight on the past")
    min_improvement: float = option(0.01, help="plateau: the relative improvement that counts as better")
    val_every: int = option(1, help="validate (and maybe checkpoint) every this many epochs, and after the last")
    tensorboard: bool = option(False, help="also write the training curves as TensorBoard events into the "
                                           "run's tensorboard/ folder")
    paper_table: bool = option(False, help="train on the dataset's (750, 4) paper table instead of the train split")
    device: str = option("cpu", help="cpu, cuda, cuda:1, ...")
    dtype: str = option("float32", help="of the weights and the data", choices=tuple(DTYPES))
    divergence_factor: float = option(1e4, help="a loss this many times the first epoch's means divergence")
    # Recorded so that the evaluation judges a run by its protocol as stored in run.json, never by a
    # folder name.
    preset: str | None = option(None, help="the preset the values came from", choices=("paper",), cli=False)
    # A default this run took because of another choice, said in one line and recorded.
    chosen_defaults: str | None = option(None, help="defaults chosen for this run, and why", cli=False)

    def __post_init__(self) -> None:
        if self.kind not in learners.LEARNERS:
            raise ValueError(f"unknown learner {self.kind!r}: expected one of {tuple(learners.LEARNERS)}")
        super().__post_init__()
        cls = learners.LEARNERS[self.kind]
        self._take_defaults(cls)
        self._check_start(cls)
        self._check_choices(cls)
        self._check_ranges()
        self._check_observations()

    def _set(self, name: str, value: Any) -> None:
        object.__setattr__(self, name, value)  # frozen: a default resolved once, as it is recorded

    def _take_defaults(self, cls: type[learners.Learner]) -> None:
        """The fields left at None take the kind's own defaults (its class's), or the observations' multi-step
        setting (said in ``chosen_defaults``)."""
        chosen = []
        if self.rollout_steps is None and self.observed and not self.paper_table:
            steps, start = OBSERVED_ROLLOUT
            start = start if self.rollout_start is None else self.rollout_start
            self._set("rollout_steps", steps)
            self._set("rollout_start", start)
            chosen.append(f"--rollout-steps {steps} --rollout-start {start}")
        if self.window_starts is None and self.observed:
            starts = cls.default_options.get("window_starts", FREE)
            self._set("window_starts", starts)
            chosen.append(f"--window-starts {starts}")
        if chosen:
            self._set("chosen_defaults", f"--observations q trains on the multi-step output error: {' '.join(chosen)}, "
                                         f"the setting docs/observations.md recommends")
        if self.free_starts and self.start_lr is None:
            self._set("start_lr", FREE_START_LR)
        if self.hidden is None:
            self._set("hidden", HIDDEN)
        self._set("hidden", tuple(int(h) for h in self.hidden))
        if self.train_trajectories is None:
            self._set("train_trajectories", 0)
        for name in ("rollout_steps", "rollout_start"):
            if getattr(self, name) is None:
                self._set(name, 0)
        if self.lr is None:
            observed = self.observed and cls.observed_lr is not None
            self._set("lr", cls.observed_lr if observed else cls.default_lr)
        for name in ("quadratic_init", "separable", "constant_force"):
            if getattr(self, name) is None:
                self._set(name, bool(cls.default_options.get(name, False)))
        if self.init is None:
            self._set("init", cls.default_options.get("init", "random"))
        if self.hold is None:  # the kind's held parameters are those of its least-squares start only
            held = cls.default_options.get("hold", ()) if self.init in ("least_squares", "auto") else ()
            self._set("hold", tuple(held))
        self._set("hold", tuple(self.hold))

    def _check_start(self, cls: type[learners.Learner]) -> None:
        """How the parameters start (``init``, ``hold``) is a kind's with the mechanism's topology."""
        if not set(self.hold) <= set(HOLDABLE):
            raise ValueError(f"hold names physical parameters among {HOLDABLE}, got {list(self.hold)}")
        if self.init not in INITS:
            raise ValueError(f"unknown init {self.init!r}: expected one of {INITS}")
        if not cls.topology and (self.init != "random" or self.constant_force or self.hold):
            raise ValueError(f"--init, --constant-force and --hold start physical parameters, which {self.kind} "
                             f"does not have")

    def _check_choices(self, cls: type[learners.Learner]) -> None:
        if self.loss not in LOSSES:
            raise ValueError(f"unknown loss {self.loss!r}: expected one of {LOSSES}")
        if self.coordinates not in COORDINATES:
            raise ValueError(f"unknown coordinates {self.coordinates!r}: expected one of {COORDINATES}")
        if self.loss == "derivative" and not cls.has_vector_field:
            raise ValueError(f"{self.kind} has no vector field: it trains on next states (--loss next_state)")
        if self.stop not in STOPS:
            raise ValueError(f"unknown stop {self.stop!r}: expected one of {STOPS}")
        if self.dtype not in DTYPES:
            raise ValueError(f"dtype must be one of {tuple(DTYPES)}, got {self.dtype!r}")
        if self.preset is not None and self.preset not in PRESETS:
            raise ValueError(f"unknown preset {self.preset!r}: expected one of {sorted(PRESETS)}")

    def _check_ranges(self) -> None:
        if not (0 <= self.smoothing < 1 and 0 <= self.min_improvement < 1):
            raise ValueError(f"smoothing and min_improvement must be in [0, 1), got {self.smoothing}, "
                             f"{self.min_improvement}")
        if self.train_trajectories < 0 or (self.train_trajectories and self.paper_table):
            raise ValueError(f"train_trajectories must be >= 0 and apply to the train split, not the paper table, got "
                             f"{self.train_trajectories}")
        for name in ("epochs", "batch_size", "rollout_batch", "rollout_every", "val_trajectories", "patience",
                     "val_every", "threads", "rollout_grow_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.lr != AUTO and not (isinstance(self.lr, float | int) and self.lr > 0):
            raise ValueError(f"lr must be positive or {AUTO!r}, got {self.lr!r}")
        for name in ("val_horizon_s", "grad_clip", "divergence_factor"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if min(self.rollout_steps, self.rollout_weight, self.weight_decay, self.lr_final, self.steps_per_epoch,
               self.rollout_start) < 0:
            raise ValueError("rollout_steps, rollout_start, rollout_weight, weight_decay, lr_final and "
                             "steps_per_epoch must be >= 0")
        if self.rollout_start > self.rollout_steps:
            raise ValueError(f"rollout_start {self.rollout_start} must not exceed rollout_steps {self.rollout_steps}")

    def _check_observations(self) -> None:
        if self.observed and (self.rollout_steps < 1 or self.paper_table):
            raise ValueError("--observations q trains on the observed trajectories through a multi-step output-error "
                             f"loss: --rollout-steps must be >= 1 (default {OBSERVED_ROLLOUT[0]}), and no paper table")
        if self.start_lr is not None and not self.free_starts:
            raise ValueError(f"start_lr is the free window starts' (--window-starts free) and must be positive, got "
                             f"{self.start_lr} with window_starts {self.window_starts}")

    def rollout_horizon(self, epoch: int) -> int:
        """Records per rollout-loss window in ``epoch`` (the curriculum; 0: no rollout loss)."""
        if not self.rollout_start:
            return self.rollout_steps
        return min(self.rollout_steps, self.rollout_start * 2 ** (epoch // self.rollout_grow_every))

    @property
    def objective(self) -> str:
        return learners.LEARNERS[self.kind].objective if self.loss == "auto" else self.loss

    @classmethod
    def from_dict(cls, raw: dict[str, Any]) -> TrainConfig:
        """A recorded config; options added since a run was written are off in it, as they were."""
        raw = upgrade_train_config(raw)
        for name in ("quadratic_init", "separable", "constant_force"):
            raw.setdefault(name, False)
        raw.setdefault("init", "random")
        # Runs from observations written before free starts started every window from the smoother.
        raw.setdefault("window_starts", SMOOTHED if raw["observations"] == OBSERVED else None)
        raw.setdefault("hold", [])
        raw["hidden"] = tuple(raw["hidden"])
        return cls(**raw)


TRAIN_FIELDS = frozenset(f.name for f in dataclasses.fields(TrainConfig))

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
