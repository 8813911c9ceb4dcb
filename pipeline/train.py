"""Training every learner on the HDF5 ground truth, with one shared loop.

The loop is the same for every kind; only the one-sample objective differs, and each kind says
which on its class (``Learner.objective``): ``nn`` matches the next recorded state (paper eq. 7),
every other kind the recorded derivatives (eq. 11 and its analogue). An optional multi-step
rollout loss (integrate k record steps, match the recorded states) is added for all kinds alike,
so every comparison is one flag.

``train`` reads as its steps: load the data, start (or resume) a ``TrainState``, run epochs of
``_train_epoch`` and ``_validate`` with a checkpoint after each, then write the run record. The
run folder's format is ``pipeline.runs``'.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline import learners
from pipeline.dataset import COORDINATES, Dataset, DatasetError, coordinate_keys, sha256
from pipeline.models import couplings as model_couplings
from pipeline.models import from_xml, joint_names
from pipeline.runs import (
    CHECKPOINT,
    DTYPES,
    LAST,
    RUN_JSON,
    check_compatible,
    load_checkpoint,
    load_learner,
    save_checkpoint,
    upgrade_train_config,
    write_record,
)

KINDS = tuple(learners.LEARNERS)
LOSSES = ("auto", "derivative", "next_state")
STOPS = ("best", "plateau")
INITS = ("random", "least_squares")
HOLDABLE = ("J", "K", "B", "k", "b")


class TrainingError(RuntimeError):
    """Training stopped: divergence or an injected failure (the last good checkpoint is kept)."""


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
        if self.hold is None:
            object.__setattr__(self, "hold", tuple(cls.default_options.get("hold", ())))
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


def stale_epochs(history: list[dict], cfg: TrainConfig) -> int:
    """Epochs since the validation rollout last got better, in the sense of ``cfg.stop``.

    A pure function of the history, so that a resumed run stops where an uninterrupted one would.
    """
    validated = [r for r in history if "val_rollout_rmse" in r]
    if not validated:
        return 0
    best, best_epoch, smoothed = math.inf, -1, None
    for record in validated:
        value = record["val_rollout_rmse"]
        if cfg.stop == "plateau":
            if math.isfinite(value):
                smoothed = value if smoothed is None else cfg.smoothing * smoothed + (1 - cfg.smoothing) * value
            value = math.inf if smoothed is None else smoothed
            if value < best * (1 - cfg.min_improvement):
                best, best_epoch = value, record["epoch"]
        elif value < best:
            best, best_epoch = value, record["epoch"]
    return history[-1]["epoch"] - best_epoch


def cosine_lr(step: int, *, total_steps: int, lr: float, lr_final: float) -> float:
    """The learning rate after ``step`` optimiser steps: cosine decay from ``lr`` to ``lr_final``
    over ``total_steps``, then ``lr_final``."""
    return lr_final + (lr - lr_final) * 0.5 * (1 + math.cos(math.pi * min(step, total_steps) / total_steps))


# ----------------------------------------------------------------------------- data


@dataclasses.dataclass(frozen=True)
class Trajectories:
    """One split as tensors: states x = (q, p), their rates, controls; each (N, T, dim)."""

    x: torch.Tensor
    xdot: torch.Tensor
    u: torch.Tensor

    @property
    def n(self) -> int:
        return self.x.shape[-1] // 2


def load_split(ds: Dataset, split: str, keys: tuple[str, str, str, str], dtype: torch.dtype,
               device: str, trajectories: slice | None = None) -> Trajectories:
    a = ds.read(split, [*keys, "ctrl"], trajectories=trajectories)
    q, p, qd, pd = (torch.as_tensor(a[k], dtype=dtype, device=device) for k in keys)
    u = torch.as_tensor(a["ctrl"], dtype=dtype, device=device)
    return Trajectories(x=torch.cat([q, p], -1), xdot=torch.cat([qd, pd], -1), u=u)


def paper_split(ds: Dataset, dtype: torch.dtype, device: str) -> Trajectories:
    """The (750, 4) [q, p, q', p'] table as one trajectory with zero control."""
    if not ds.has("paper_table"):
        raise DatasetError(f"{ds.path} has no paper_table (only single-joint datasets do)")
    table = torch.as_tensor(ds.root("paper_table"), dtype=dtype, device=device)
    m = len(ds.attrs["actuator_names"])
    return Trajectories(x=table[None, :, :2], xdot=table[None, :, 2:], u=table.new_zeros(1, len(table), m))


@dataclasses.dataclass(frozen=True)
class TrainingData:
    """What a run trains and validates on, and where it came from."""

    ds: Dataset
    keys: tuple[str, str, str, str]
    train: Trajectories
    val: Trajectories
    dt: float  # record interval (s)
    val_steps: int  # records of the validation rollout
    provenance: dict[str, Any]  # stored in every checkpoint and in run.json


def load_data(cfg: TrainConfig, data_path: Path, device: str, dtype: torch.dtype) -> TrainingData:
    """The training and validation splits in the config's coordinates, checked before anything is written."""
    ds = Dataset(data_path)
    state = learners.LEARNERS[cfg.kind].state
    if cfg.paper_table and state != "momentum":
        raise ValueError(f"the paper table holds [q, p, q', p']: {cfg.kind}'s state is (q, q'), train it on the "
                         f"trajectories instead")
    keys = coordinate_keys(ds, cfg.coordinates, state)
    train = paper_split(ds, dtype, device) if cfg.paper_table else load_split(ds, "train", keys, dtype, device)
    val = load_split(ds, "val", keys, dtype, device, trajectories=slice(0, cfg.val_trajectories))
    if cfg.rollout_steps >= train.x.shape[1]:
        raise ValueError(f"rollout_steps {cfg.rollout_steps} must be shorter than a trajectory "
                         f"({train.x.shape[1]} records)")
    provenance = {"path": str(data_path), "sha256": sha256(Path(data_path)),
                  "schema_version": ds.attrs["schema_version"], "model_name": ds.attrs["model_name"],
                  "model_sha256": ds.attrs["model_sha256"], "coordinates": list(keys), "dt": ds.dt}
    return TrainingData(ds=ds, keys=keys, train=train, val=val, dt=ds.dt,
                        val_steps=max(1, round(cfg.val_horizon_s / ds.dt)), provenance=provenance)


def learner_config(cfg: TrainConfig, ds: Dataset, train: Trajectories) -> learners.LearnerConfig:
    """Architecture, scales (from the training split) and, for the physical family, its mechanism's topology."""
    n, m = train.n, train.u.shape[-1]
    flat = lambda t: t.reshape(-1, t.shape[-1]).cpu().numpy()  # noqa: E731
    x, xd, u = flat(train.x), flat(train.xdot), flat(train.u)
    scales = learners.fit_scales(x[:, :n], x[:, n:], u, xd[:, :n], xd[:, n:], ds.dt)
    extra: dict[str, Any] = {}
    if learners.LEARNERS[cfg.kind].family == "physical":
        mj = from_xml(ds.model_xml)
        names = joint_names(mj)
        extra["couplings"] = tuple((names.index(c.joint_i), names.index(c.joint_j)) for c in model_couplings(mj))
        if n != len(names):
            if not ds.has("constraint_matrix"):
                raise DatasetError(f"{ds.path}: the physical model needs an affine joint equality (constraint_matrix)")
            extra["constraint_matrix"] = ds.root("constraint_matrix").tolist()
    for option in ("constant_g", "constant_force", "quadratic_init", "separable"):
        if getattr(cfg, option):
            extra[option] = True
    lcfg = learners.LearnerConfig(n=n, m=m, hidden=cfg.hidden, activation=cfg.activation, scales=scales,
                                  integrator=cfg.integrator, **extra)
    if cfg.init == "least_squares":  # the fit is recorded in the config, as any initial guess
        lcfg = dataclasses.replace(lcfg, physical_init=learners.least_squares_init(lcfg, x, xd, u))
    return lcfg


@contextlib.contextmanager
def _torch_threads(count: int) -> Iterator[None]:
    before = torch.get_num_threads()
    torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _device(name: str) -> str:
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"--device {name}: no CUDA device is available here")
    return name


# ----------------------------------------------------------------------------- losses and validation


def _objective(model: learners.Learner, cfg: TrainConfig, x, u, target, dt: float) -> torch.Tensor:
    if cfg.objective == "derivative":
        return learners.derivative_loss(model, x, u, target)
    return learners.next_state_loss(model, x, u, target, dt)


def _one_sample_batches(data: Trajectories, cfg: TrainConfig, gen: torch.Generator,
                        steps: int = 0) -> Iterator[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
    """Shuffled minibatches of (x, u, target): ``steps`` of them, or one pass over all samples (0)."""
    N, T = data.x.shape[:2]
    idx_t = T - 1 if cfg.objective == "next_state" else T  # next-state pairs (t, t + 1)
    total = N * idx_t
    if steps:
        order = torch.randint(total, (steps * cfg.batch_size,), generator=gen).to(data.x.device)
    else:
        order = torch.randperm(total, generator=gen).to(data.x.device)
    for start in range(0, len(order), cfg.batch_size):
        sel = order[start : start + cfg.batch_size]
        b, t = sel // idx_t, sel % idx_t
        if cfg.objective == "next_state":
            yield data.x[b, t], data.u[b, t], data.x[b, t + 1]
        else:
            yield data.x[b, t], data.u[b, t], data.xdot[b, t]


def _windows(data: Trajectories, k: int, size: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Random windows: x_seq (size, k + 1, 2n), u_seq (size, k, m)."""
    N, T = data.x.shape[:2]
    b = torch.randint(N, (size,), generator=gen).to(data.x.device)
    t0 = torch.randint(T - k, (size,), generator=gen).to(data.x.device)
    steps = torch.arange(k + 1, device=data.x.device)
    t = t0[:, None] + steps[None]
    return data.x[b[:, None], t], data.u[b[:, None], t[:, :-1]]


def rollout_rmse(model: learners.Learner, data: Trajectories, dt: float, steps: int) -> float:
    """RMSE of q over ``steps`` records, rolled out from each trajectory's first state (rad)."""
    steps = min(steps, data.x.shape[1] - 1)
    with torch.inference_mode():
        pred = learners.rollout(model, data.x[:, 0], data.u[:, :steps], dt)
    err = (pred[:, 1:, : data.n] - data.x[:, 1 : steps + 1, : data.n]).detach()
    value = float(torch.sqrt((err**2).mean()))
    return value if math.isfinite(value) else float("inf")


VAL_LOSS_SAMPLES = 32768  # enough for a stable mean; a bigger validation split is sampled down to it


def _validation_loss(model: learners.Learner, cfg: TrainConfig, data: Trajectories, dt: float) -> float:
    total, count = 0.0, 0
    gen = torch.Generator().manual_seed(0)  # the same samples every epoch
    batch = 4096
    samples = data.x.shape[0] * data.x.shape[1]
    steps = 0 if samples <= VAL_LOSS_SAMPLES else VAL_LOSS_SAMPLES // batch
    for x, u, target in _one_sample_batches(data, dataclasses.replace(cfg, batch_size=batch), gen, steps):
        with torch.inference_mode():
            total += float(_objective(model, cfg, x, u, target, dt)) * len(x)
        count += len(x)
    return total / count


# ----------------------------------------------------------------------------- the loop's state and steps


@dataclasses.dataclass
class TrainState:
    """Everything that changes during a run; ``last.pt`` holds all of it, so a resume continues exactly."""

    model: learners.Learner
    opt: torch.optim.Optimizer
    sched: torch.optim.lr_scheduler.LRScheduler
    gen: torch.Generator
    history: list[dict] = dataclasses.field(default_factory=list)
    best: dict = dataclasses.field(default_factory=lambda: {"val_rollout_rmse": float("inf"), "epoch": -1})
    epoch: int = 0  # the next epoch to run
    step: int = 0  # optimiser steps taken
    finished: bool = False  # completed or stopped early: a resume has nothing left to do

    @property
    def first_loss(self) -> float | None:
        """The first epoch's training loss, the yardstick of divergence."""
        return self.history[0]["train_loss"] if self.history else None


def _start(cfg: TrainConfig, lcfg: learners.LearnerConfig, data: TrainingData, device: str,
           dtype: torch.dtype) -> TrainState:
    """A fresh model, optimiser, schedule and sampling generator, all from ``cfg.seed``."""
    model = learners.build(cfg.kind, lcfg, dtype=dtype, device=device)
    for name in cfg.hold:
        getattr(model, f"log_{name}").requires_grad_(False)
    trained = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.Adam(trained, lr=cfg.lr, weight_decay=cfg.weight_decay)
    train = data.train
    batches = cfg.steps_per_epoch or math.ceil(train.x.shape[0] * train.x.shape[1] / cfg.batch_size)
    total = cfg.epochs * batches
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: cosine_lr(s, total_steps=total, lr=cfg.lr, lr_final=cfg.lr_final) / cfg.lr)
    return TrainState(model=model, opt=opt, sched=sched, gen=torch.Generator().manual_seed(cfg.seed))


def _resume(state: TrainState, cfg: TrainConfig, data: TrainingData, out_dir: Path) -> bool:
    """Restores ``state`` from ``out_dir/last.pt``; True when that run had already finished.

    Raises:
        ValueError: a checkpoint of another dataset, dimensions or config.
    """
    saved = load_checkpoint(out_dir / LAST)
    check_compatible(saved, data.ds, data.keys)
    if saved["dataset"]["sha256"] != data.provenance["sha256"]:
        raise ValueError(f"cannot resume {out_dir}: it was trained on {saved['dataset']['path']} "
                         f"(sha256 {saved['dataset']['sha256'][:12]}), not on this dataset")
    if TrainConfig.from_dict(saved["train_config"]).to_dict() != cfg.to_dict():
        raise ValueError(f"cannot resume {out_dir}: its config differs from this run's")
    state.model.load_state_dict(saved["weights"])
    state.opt.load_state_dict(saved["optimizer"])
    state.sched.load_state_dict(saved["scheduler"])
    state.gen.set_state(saved["generator"])
    state.history, state.best = saved["history"], saved["best"]
    state.epoch, state.step = saved["epoch"] + 1, saved["step"]
    return bool(saved.get("finished"))


def _train_epoch(state: TrainState, cfg: TrainConfig, data: TrainingData,
                 fail_at_step: int | None) -> tuple[list[float], list[float], str | None]:
    """One epoch of optimiser steps: its losses, its rollout losses, and a divergence message or None."""
    model, train, dt = state.model, data.train, data.dt
    model.train()
    losses, roll_losses = [], []
    for x, u, target in _one_sample_batches(train, cfg, state.gen, cfg.steps_per_epoch):
        loss = _objective(model, cfg, x, u, target, dt)
        horizon = cfg.rollout_horizon(state.epoch)
        if horizon and state.step % cfg.rollout_every == 0:
            xs, us = _windows(train, horizon, cfg.rollout_batch, state.gen)
            roll = learners.rollout_loss(model, xs, us, dt)
            roll_losses.append(float(roll.detach()))
            loss = loss + cfg.rollout_weight * roll
        if fail_at_step is not None and state.step == fail_at_step:
            loss = loss * float("nan")
        value = float(loss.detach())
        first = state.first_loss
        if not math.isfinite(value) or (first is not None and value > cfg.divergence_factor * first):
            return losses, roll_losses, f"diverged at epoch {state.epoch} (loss {value:.3g})"
        state.opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        state.opt.step()
        state.sched.step()
        state.step += 1
        losses.append(value)
    model.eval()
    return losses, roll_losses, None


def _validate(state: TrainState, cfg: TrainConfig, data: TrainingData) -> dict[str, float]:
    """The one-sample loss and the q RMSE of ``cfg.val_horizon_s`` rollouts on the validation split."""
    return {"val_loss": _validation_loss(state.model, cfg, data.val, data.dt),
            "val_rollout_rmse": rollout_rmse(state.model, data.val, data.dt, data.val_steps)}


def _payload(state: TrainState, cfg: TrainConfig, lcfg: learners.LearnerConfig, data: TrainingData, epoch: int,
             *, full: bool) -> dict[str, Any]:
    """A checkpoint: the weights with everything needed to rebuild and audit them; ``full`` adds a resume's state."""
    out = {"weights": state.model.state_dict(), "learner_config": lcfg.to_dict(), "train_config": cfg.to_dict(),
           "dataset": data.provenance, "epoch": epoch, "best": state.best}
    if full:
        out.update(optimizer=state.opt.state_dict(), scheduler=state.sched.state_dict(),
                   generator=state.gen.get_state(), history=state.history, step=state.step, finished=state.finished)
    return out


def _run_epochs(state: TrainState, cfg: TrainConfig, lcfg: learners.LearnerConfig, data: TrainingData,
                out_dir: Path, progress: Callable[[dict], None] | None, fail_at_step: int | None) -> str:
    """Epochs until the budget, early stopping or divergence; checkpoints after each. Returns why it stopped."""
    t_start = time.perf_counter()
    while state.epoch < cfg.epochs:
        epoch = state.epoch
        losses, roll_losses, diverged = _train_epoch(state, cfg, data, fail_at_step)
        if diverged:
            return diverged
        record = {"epoch": epoch, "train_loss": float(np.mean(losses)), "seconds": time.perf_counter() - t_start,
                  "lr": state.sched.get_last_lr()[0]}
        if roll_losses:
            record["train_rollout_loss"] = float(np.mean(roll_losses))
        validate = (epoch + 1) % cfg.val_every == 0 or epoch + 1 == cfg.epochs
        if validate:
            record.update(_validate(state, cfg, data))
        state.history.append(record)
        if validate and record["val_rollout_rmse"] < state.best["val_rollout_rmse"]:
            state.best = {"val_rollout_rmse": record["val_rollout_rmse"], "epoch": epoch,
                          "val_loss": record["val_loss"]}
            save_checkpoint(out_dir / CHECKPOINT, _payload(state, cfg, lcfg, data, epoch, full=False))
        save_checkpoint(out_dir / LAST, _payload(state, cfg, lcfg, data, epoch, full=True))
        if progress is not None:
            progress(record)
        state.epoch += 1
        if stale_epochs(state.history, cfg) >= cfg.patience:
            kind = "early stop" if cfg.stop == "best" else "plateau"
            return f"{kind} at epoch {epoch} (best epoch {state.best['epoch']})"
    return "completed"


def train(cfg: TrainConfig, data_path: Path, out_dir: Path, *, resume: bool = False,
          progress: Callable[[dict], None] | None = None, fail_at_step: int | None = None) -> dict:
    """Trains one model and writes its run folder.

    Args:
        cfg: the run's configuration.
        data_path: an HDF5 dataset from ``pipeline data``.
        out_dir: run folder (created); holds ``checkpoint.pt``, ``last.pt`` and ``run.json``.
        resume: continue from ``out_dir/last.pt`` (the config must be the same).
        progress: called after every epoch with the epoch's record.
        fail_at_step: test hook: replace the loss by NaN at this optimiser step.

    Returns:
        The run record (also in ``run.json``).

    Raises:
        TrainingError: divergence; the best checkpoint so far is kept.
        ValueError, DatasetError: bad inputs, before anything is written.
    """
    with _torch_threads(cfg.threads):
        return _train(cfg, data_path, out_dir, resume, progress, fail_at_step)


def _train(cfg: TrainConfig, data_path: Path, out_dir: Path, resume: bool, progress: Callable[[dict], None] | None,
           fail_at_step: int | None) -> dict:
    device, dtype = _device(cfg.device), DTYPES[cfg.dtype]
    data = load_data(cfg, data_path, device, dtype)
    out_dir = Path(out_dir)
    torch.manual_seed(cfg.seed)
    lcfg = learner_config(cfg, data.ds, data.train)
    state = _start(cfg, lcfg, data, device, dtype)
    out_dir.mkdir(parents=True, exist_ok=True)
    if resume:
        if _resume(state, cfg, data, out_dir) and (out_dir / RUN_JSON).is_file():
            return json.loads((out_dir / RUN_JSON).read_text())  # nothing left to do
    else:
        # A fresh run into a used folder: the old record must not outlive the old weights.
        (out_dir / RUN_JSON).unlink(missing_ok=True)
    t_start = time.perf_counter()
    stopped = _run_epochs(state, cfg, lcfg, data, out_dir, progress, fail_at_step)
    diverged = stopped.startswith("diverged")
    if state.history and not diverged:
        state.finished = True
        save_checkpoint(out_dir / LAST, _payload(state, cfg, lcfg, data, state.history[-1]["epoch"], full=True))
    run = {"train_config": cfg.to_dict(), "learner_config": lcfg.to_dict(), "dataset": data.provenance,
           "history": state.history, "best": state.best, "stopped": stopped, "seconds": time.perf_counter() - t_start,
           "final": state.history[-1] if state.history else None}
    if state.model.family == "physical" and (out_dir / CHECKPOINT).exists():
        best_model, _ = load_learner(out_dir, device=device)
        run["identified"] = {k: v.detach().cpu().tolist() for k, v in best_model.physical_parameters().items()}
    write_record(out_dir, run)
    if diverged:
        best = state.best["epoch"]
        kept = f"kept the checkpoint of epoch {best}" if best >= 0 else "no checkpoint was written"
        raise TrainingError(f"training {cfg.kind} {stopped}: {kept} in {out_dir}")
    return run
