"""Training every learner on the HDF5 ground truth, with one shared loop.

The loop is the same for every kind; only the one-sample objective differs, and each kind says
which on its class (``Learner.objective``): ``nn`` matches the next recorded state (paper eq. 7),
every other kind the recorded derivatives (eq. 11 and its analogue). An optional multi-step
rollout loss (integrate k record steps, match the recorded states) is added for all kinds alike,
so every comparison is one flag.

``train`` reads as its steps: load the data, start (or resume) a ``TrainState``, run epochs of
``_train_epoch`` and ``_validate`` with a checkpoint after each, then write the run record. The
run folder's format is ``pipeline.runs.checkpoint``'s and ``pipeline.records.run``'s, its config
``pipeline.training.config``'s.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline import learners
from pipeline.records.run import COMPLETED, RUN_JSON, Best, Epoch, FreeStarts, LrSearch, RunRecord, read_run
from pipeline.runs.checkpoint import CHECKPOINT, DTYPES, LAST, Checkpoint, check_dimensions, read_checkpoint
from pipeline.runs.kind import RunFailed
from pipeline.runs.writer import RunWriter, run_key
from pipeline.training.config import (  # noqa: F401  (the training API, re-exported)
    AUTO,
    COORDINATES,
    HOLDABLE,
    INITS,
    LOSSES,
    PRESETS,
    STOPS,
    TRAIN_FIELDS,
    TrainConfig,
    config,
)
from pipeline.training.schedule import cosine_lr, cosine_schedule  # noqa: F401  (cosine_lr: the training API)
from pipeline.training.shooting import StartTable, free_start_loss, residuals
from pipeline.training.splits import Trajectories, observed_start, observed_windows, windows
from pipeline.training.start import (  # noqa: F401  (the training API, re-exported)
    Init,
    TrainingData,
    learner_config,
    load_data,
    resolve_start,
)


class TrainingError(RunFailed):
    """Training failed: divergence, no finite validation, or an injected failure (the last good checkpoint is
    kept, and a run with none leaves no checkpoint)."""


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


def rollout_rmse(model: learners.Learner, data: Trajectories, dt: float, steps: int) -> float:
    """RMSE of q over ``steps`` records, rolled out from each trajectory's first state (rad); from
    observations, from ``observed_start`` and against the observed angles."""
    if data.q_obs is not None:
        t0, x0 = observed_start(data, model, dt)
        target = data.q_obs
    else:
        t0, x0, target = 0, data.x[:, 0], data.x[..., : data.n]
    steps = min(steps, data.x.shape[1] - 1 - t0)
    with torch.inference_mode():
        pred = learners.rollout(model, x0, data.u[:, t0 : t0 + steps], dt)
    err = (pred[:, 1:, : data.n] - target[:, t0 + 1 : t0 + steps + 1]).detach()
    value = float(torch.sqrt((err**2).mean()))
    return value if math.isfinite(value) else float("inf")


FREE_STARTS = "free_starts"  # last.pt's optimizer state holds the free window starts under this key
VAL_LOSS_SAMPLES = 32768  # enough for a stable mean; a bigger validation split is sampled down to it
VAL_WINDOWS = 512  # the output error's validation windows


def _output_error(model: learners.Learner, data: Trajectories, k: int, size: int, gen: torch.Generator,
                  dt: float) -> torch.Tensor:
    q0, qd0, us, qs = observed_windows(data, k, size, gen)
    return learners.output_error_loss(model, model.state_from_velocity(q0, qd0), us, qs, dt)


def _validation_loss(model: learners.Learner, cfg: TrainConfig, data: Trajectories, dt: float) -> float:
    if data.q_obs is not None:  # the output error of the same windows every epoch
        with torch.inference_mode():
            return float(_output_error(model, data, cfg.rollout_steps, VAL_WINDOWS, torch.Generator().manual_seed(0),
                                       dt))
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
    starts: StartTable | None = None  # the free window starts, fitted beside the weights

    @property
    def first_loss(self) -> float | None:
        """The first epoch's training loss, the yardstick of divergence."""
        return self.history[0]["train_loss"] if self.history else None


def _start(cfg: TrainConfig, lcfg: learners.LearnerConfig, start: Init, data: TrainingData, device: str,
           dtype: torch.dtype) -> TrainState:
    """A fresh model, optimiser, schedule and sampling generator, all from ``cfg.seed``."""
    model = learners.build(cfg.kind, lcfg, dtype=dtype, device=device)
    if start.hold:
        model.hold_parameters(start.hold)
    trained = [p for p in model.parameters() if p.requires_grad]
    groups = [{"params": trained}]
    starts = None
    if cfg.window_starts == "free":  # a parameter group of their own: their own rate, no weight decay
        starts = StartTable(data.train, cfg.rollout_steps)
        groups.append({"params": [starts.table], "lr": cfg.start_lr, "weight_decay": 0.0})
    opt = torch.optim.Adam(groups, lr=cfg.lr, weight_decay=cfg.weight_decay)
    train = data.train
    batches = cfg.steps_per_epoch or math.ceil(train.x.shape[0] * train.x.shape[1] / cfg.batch_size)
    total = cfg.epochs * batches
    sched = cosine_schedule(opt, total_steps=total, lr=cfg.lr, lr_final=cfg.lr_final)
    return TrainState(model=model, opt=opt, sched=sched, gen=torch.Generator().manual_seed(cfg.seed), starts=starts)


def _resume(state: TrainState, cfg: TrainConfig, data: TrainingData, out_dir: Path) -> bool:
    """Restores ``state`` from ``out_dir/last.pt``; True when that run had already finished.

    Raises:
        ValueError: a checkpoint of another dataset, dimensions or config.
    """
    saved = read_checkpoint(out_dir / LAST)
    trained_on = saved.trained_on
    check_dimensions(saved.n, saved.m, trained_on.model_name, data.ds, data.keys)
    if trained_on.sha256 != data.provenance.sha256:
        raise ValueError(f"cannot resume {out_dir}: it was trained on {trained_on.path} "
                         f"(sha256 {trained_on.sha256[:12]}), not on this dataset")
    if TrainConfig.from_dict(dict(saved.train_config)).to_dict() != cfg.to_dict():
        raise ValueError(f"cannot resume {out_dir}: its config differs from this run's")
    for field, implied in type(state.model).legacy_config.items():  # a choice older checkpoints did not record
        theirs, ours = saved.learner_config.get(field, implied), getattr(state.model.config, field)
        if theirs != ours:
            raise ValueError(f"cannot resume {out_dir}: its {cfg.kind} model was built with {field} {theirs}, "
                             f"this code builds it with {ours}: train it again")
    state.model.load_state_dict(saved.weights)
    optimizer = dict(saved.optimizer)
    table = optimizer.pop(FREE_STARTS, None)
    if state.starts is not None:
        state.starts.load_state_dict(table)
    state.opt.load_state_dict(optimizer)
    state.sched.load_state_dict(saved.scheduler)
    state.gen.set_state(saved.generator)
    state.history, state.best = saved.history, dict(saved.best)
    state.epoch, state.step = saved.epoch + 1, saved.step
    return bool(saved.finished)


def _train_epoch(state: TrainState, cfg: TrainConfig, data: TrainingData,
                 fail_at_step: int | None) -> tuple[list[float], list[float], list[float], str | None]:
    """One epoch of optimiser steps: its losses, its rollout losses, its continuity terms (free window starts)
    and a divergence message or None."""
    model, train, dt = state.model, data.train, data.dt
    model.train()
    losses, roll_losses, continuities = [], [], []
    horizon = cfg.rollout_horizon(state.epoch)
    for x, u, target in _one_sample_batches(train, cfg, state.gen, cfg.steps_per_epoch):
        if state.starts is not None:  # the output error from free starts, tied to the next start
            loss, continuity = free_start_loss(model, state.starts, train, horizon, cfg.rollout_batch, state.gen, dt)
            if continuity is not None:
                continuities.append(float(continuity.detach()))
                loss = loss + cfg.continuity_weight * continuity
        elif train.q_obs is not None:  # observations only: the output error is the whole loss, every step
            loss = _output_error(model, train, horizon, cfg.rollout_batch, state.gen, dt)
        else:
            loss = _objective(model, cfg, x, u, target, dt)
        if horizon and train.q_obs is None and state.step % cfg.rollout_every == 0:
            xs, us = windows(train, horizon, cfg.rollout_batch, state.gen)
            roll = learners.rollout_loss(model, xs, us, dt)
            roll_losses.append(float(roll.detach()))
            loss = loss + cfg.rollout_weight * roll
        if fail_at_step is not None and state.step == fail_at_step:
            loss = loss * float("nan")
        value = float(loss.detach())
        first = state.first_loss
        if not math.isfinite(value) or (first is not None and value > cfg.divergence_factor * first):
            return losses, roll_losses, continuities, f"diverged at epoch {state.epoch} (loss {value:.3g})"
        state.opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        state.opt.step()
        state.sched.step()
        state.step += 1
        losses.append(value)
    model.eval()
    return losses, roll_losses, continuities, None


def _validate(state: TrainState, cfg: TrainConfig, data: TrainingData) -> dict[str, float]:
    """The one-sample loss and the q RMSE of ``cfg.val_horizon_s`` rollouts on the validation split."""
    return {"val_loss": _validation_loss(state.model, cfg, data.val, data.dt),
            "val_rollout_rmse": rollout_rmse(state.model, data.val, data.dt, data.val_steps)}


def _payload(state: TrainState, cfg: TrainConfig, lcfg: learners.LearnerConfig, data: TrainingData, epoch: int,
             *, full: bool) -> dict[str, Any]:
    """A checkpoint: the weights with everything needed to rebuild and audit them; ``full`` adds a resume's state."""
    optimizer = state.opt.state_dict()
    if state.starts is not None:  # the free starts are the optimiser's alone: no checkpoint.pt reader needs them
        optimizer[FREE_STARTS] = state.starts.state_dict()
    resume = dict(optimizer=optimizer, scheduler=state.sched.state_dict(), generator=state.gen.get_state(),
                  history=state.history, step=state.step, finished=state.finished) if full else {}
    return Checkpoint(weights=state.model.state_dict(), learner_config=lcfg.to_dict(), train_config=cfg.to_dict(),
                      dataset=data.provenance.to_dict(), epoch=epoch, best=state.best, **resume).payload()


def _run_epochs(state: TrainState, cfg: TrainConfig, lcfg: learners.LearnerConfig, data: TrainingData,
                writer: RunWriter, fail_at_step: int | None) -> str:
    """Epochs until the budget, early stopping or divergence; checkpoints after each. Returns why it stopped."""
    t_start = time.perf_counter()
    while state.epoch < cfg.epochs:
        epoch = state.epoch
        losses, roll_losses, continuities, diverged = _train_epoch(state, cfg, data, fail_at_step)
        if diverged:
            return diverged
        record = {"epoch": epoch, "train_loss": float(np.mean(losses)), "seconds": time.perf_counter() - t_start,
                  "lr": state.sched.get_last_lr()[0]}
        if roll_losses:
            record["train_rollout_loss"] = float(np.mean(roll_losses))
        if continuities:
            record["train_continuity"] = float(np.mean(continuities))
        validate = (epoch + 1) % cfg.val_every == 0 or epoch + 1 == cfg.epochs
        if validate:
            record.update(_validate(state, cfg, data))
        state.history.append(record)
        if validate and record["val_rollout_rmse"] < state.best["val_rollout_rmse"]:
            state.best = {"val_rollout_rmse": record["val_rollout_rmse"], "epoch": epoch,
                          "val_loss": record["val_loss"]}
            writer.checkpoint(_payload(state, cfg, lcfg, data, epoch, full=False))
        writer.last(_payload(state, cfg, lcfg, data, epoch, full=True))
        writer.epoch(record)
        state.epoch += 1
        if stale_epochs(state.history, cfg) >= cfg.patience:
            kind = "early stop" if cfg.stop == "best" else "plateau"
            return f"{kind} at epoch {epoch} (best epoch {state.best['epoch']})"
    return COMPLETED


def train(cfg: TrainConfig, data_path: Path, out_dir: Path, *, resume: bool = False,
          progress: Callable[[Epoch], None] | None = None, fail_at_step: int | None = None,
          lr_search: LrSearch | None = None, key: str | None = None) -> RunRecord:
    """Trains one model and writes its run folder.

    Args:
        cfg: the run's configuration.
        data_path: an HDF5 dataset from ``pipeline data``.
        out_dir: run folder (created); holds ``checkpoint.pt``, ``last.pt`` and ``run.json``.
        resume: continue from ``out_dir/last.pt`` (the config must be the same).
        progress: called after every epoch with the epoch's record.
        fail_at_step: test hook: replace the loss by NaN at this optimiser step.
        lr_search: the search that chose ``cfg.lr`` (``pipeline.training.tuning``), recorded in run.json.
        key: the run's key (``runs.writer.run_key``); default: that of ``cfg`` on this dataset.

    Returns:
        The run record (also in ``run.json``).

    Raises:
        TrainingError: divergence, or no finite validation rollout; the best checkpoint so far is kept, and a
            run that never validated finitely keeps none (its run.json says why).
        ValueError, DatasetError: bad inputs, before anything is written.
    """
    if cfg.lr == AUTO:
        raise ValueError("lr auto is chosen before training: pipeline.training.tuning.search_lr, which the learned "
                         "kinds' train runs")
    with _torch_threads(cfg.threads):
        return _train(cfg, data_path, out_dir, resume, progress, fail_at_step, lr_search, key)


def _train(cfg: TrainConfig, data_path: Path, out_dir: Path, resume: bool, progress: Callable[[Epoch], None] | None,
           fail_at_step: int | None, lr_search: LrSearch | None, key: str | None) -> RunRecord:
    device, dtype = _device(cfg.device), DTYPES[cfg.dtype]
    data = load_data(cfg, data_path, device, dtype)
    out_dir = Path(out_dir)
    torch.manual_seed(cfg.seed)
    start = resolve_start(cfg, data.train, data.dt)
    lcfg = learner_config(cfg, data.ds, data.train, start)
    state = _start(cfg, lcfg, start, data, device, dtype)
    writer = RunWriter(out_dir, key or run_key(cfg.kind, data.provenance.sha256, cfg.to_dict()),
                       curves=cfg.tensorboard, progress=progress)
    if resume and _resume(state, cfg, data, out_dir) and (out_dir / RUN_JSON).is_file():
        return read_run(out_dir)  # nothing left to do
    writer.begin(resume=resume, first_epoch=state.epoch)
    t_start = time.perf_counter()
    try:
        stopped = _run_epochs(state, cfg, lcfg, data, writer, fail_at_step)
    finally:
        writer.close()
    best = Best.from_dict(state.best)
    failed = stopped.startswith("diverged") or not best.finite
    if not failed:
        state.finished = True
        writer.last(_payload(state, cfg, lcfg, data, state.history[-1]["epoch"], full=True))
    elif not stopped.startswith("diverged"):
        stopped = (f"diverged: its {cfg.val_horizon_s:g} s validation rollout was not finite at any of "
                   f"{len(state.history)} epochs (start: {start.init})")
    history = tuple(Epoch.from_dict(e) for e in state.history)
    run = writer.finish(train_config=cfg.to_dict(), learner_config=lcfg.to_dict(), dataset=data.provenance,
                        history=history, best=best, stopped=stopped, seconds=time.perf_counter() - t_start,
                        final=history[-1] if history else None, start=start,
                        identified=_identified(lcfg, cfg, out_dir, device, dtype),
                        free_starts=None if failed else _free_starts(state, data), lr_search=lr_search)
    if failed:
        kept = f"kept the checkpoint of epoch {best.epoch}" if best.finite else "no checkpoint was written"
        raise TrainingError(f"training {cfg.kind} {stopped}: {kept} in {out_dir}")
    return run


def _free_starts(state: TrainState, data: TrainingData) -> FreeStarts | None:
    """Where the free window starts ended, with the last weights (None without them)."""
    if state.starts is None:
        return None
    return residuals(state.model, state.starts, data.train, data.dt)


def _identified(lcfg: learners.LearnerConfig, cfg: TrainConfig, out_dir: Path, device: str,
                dtype: torch.dtype) -> dict[str, list] | None:
    """The parameters of a kind that identifies the mechanism's (``Learner.identifies``) at its best checkpoint,
    in physical units; None for the other kinds or where no checkpoint was written."""
    if not learners.LEARNERS[cfg.kind].identifies or not (out_dir / CHECKPOINT).exists():
        return None
    model = learners.build(cfg.kind, lcfg, dtype=dtype, device=device)
    model.load_state_dict(read_checkpoint(out_dir / CHECKPOINT).weights)
    return {k: v.detach().cpu().tolist() for k, v in model.physical_parameters().items()}
