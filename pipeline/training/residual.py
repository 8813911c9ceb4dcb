"""The residual on MuJoCo's own step: a prior MJCF rolled out by MuJoCo, with a learned generalised force.

The correction f_theta(q, q', tendon lengths, u) is an MLP whose last layer starts at zero; it enters MuJoCo as
``qfrc_applied``, held over each record as the control is (``sim.stepping``). So the untrained residual is the
prior's MuJoCo rollout, bit for bit, and every rollout, trained or not, is MuJoCo's own: the prior's
integrator, timestep and constraints.

``fit`` trains it on the multi-step output error: windows of ``window_s`` cut on a fixed grid of the training
trajectories, each rolled out through MuJoCo from its start and compared with the recorded q (or, from
observations, the observed q). The gradient reaches the weights through MuJoCo's transition Jacobians
(``stepping.record_step``). From observations each window's initial state is a parameter (multiple
shooting, Forgione & Piga 2021): started at the state whose rollout through the prior best fits the window's
observed angles, fitted with the weights, and tied to the next window's start by a continuity term, so that
no window's error is a start estimate's.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import mujoco
import numpy as np
import torch
from torch import nn

from pipeline.data import sensors
from pipeline.data.dataset import Dataset
from pipeline.data.schema import CTRL_OBS, Q_OBS
from pipeline.learners.config import ACTIVATION_NAMES
from pipeline.learners.mlp import mlp
from pipeline.options import option, option_from
from pipeline.records.run import Epoch
from pipeline.runs import estimate
from pipeline.runs.options import FREE, RunOptions
from pipeline.runs.prior import Prior
from pipeline.sim import constraints, floors, simulate, stepping
from pipeline.training.config import TrainConfig
from pipeline.training.schedule import cosine_schedule
from pipeline.training.shooting import StartParameters

# The windows' starts fitted through the prior: from the smoother's guess Gauss-Newton has converged in two
# iterations (the fit's error then moves in its third digit); every iteration is 2n + 2 rollouts of every window.
START_ITERATIONS = 2
OUTPUT_SCALE_RANGE = (1e-3, 1.0)  # the default unit's bounds: a prior exact to the noise, one off by its whole size
FORCE_FLOOR = 1e-3  # of the largest joint's force scale: a joint the actuators barely reach still gets a scale
FINAL_LR_FRACTION = 0.05  # every group's rate decays to a twentieth of its own
# The residual's own values of the options whose default is the kind's own: its correction is a smaller MLP than
# the learners' (a force on top of MuJoCo's, not the dynamics), and each window's start is fitted before training
# (and, from observations, with it), so a few dozen trajectories keep every window visited several times within
# the budget.
DEFAULTS = {"lr": 2e-3, "hidden": (64, 64), "train_trajectories": 32}


@dataclasses.dataclass(frozen=True)
class ResidualConfig(RunOptions):
    """How the residual is trained (beside the options every kind shares: ``RunOptions``)."""

    # Each step costs MuJoCo (1 + 2 nv + nv) rollouts of every window's records (the finite differences):
    # its budget is counted in steps of its own, as sysid's is in iterations.
    steps: int = option(150, help="optimiser steps", flag="residual-steps")
    windows: int = option(8, help="windows per optimiser step", flag="residual-windows")
    # Forgione & Piga found windows of tens of records or more best; half a second holds a few of the
    # finger's periods at 100 Hz.
    window_s: float = option(0.5, help="each training window's length (s)", flag="residual-window-s")
    lr: float | None = option_from(TrainConfig, "lr")
    hidden: tuple[int, ...] | None = option_from(TrainConfig, "hidden")
    # A prior is off by a force of about its relative error: a prior fitted to the data by a percent of the
    # actuators' force, one 40 % off by tens of percent. With the correction's unit at that size, Adam's first
    # steps (each of about the learning rate in every weight) move the rollout by about the prior's own error,
    # neither throwing it far from the prior's nor taking thousands of steps to reach the force it lacks.
    output_scale: float | None = option(None, help="the correction's unit, a fraction of each joint's RMS actuator "
                                                   "force (default: the prior's validation RMSE over the angles' "
                                                   "spread)", flag="residual-output-scale")
    activation: str = option_from(TrainConfig, "activation")
    grad_clip: float = option_from(TrainConfig, "grad_clip")
    validate_every: int = option(25, help="validate (and keep the best weights) every this many steps",
                                 flag="residual-validate-every")

    def __post_init__(self) -> None:
        super().__post_init__()
        for name, value in DEFAULTS.items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        if min(self.steps, self.windows, self.validate_every) < 1:
            raise ValueError("residual steps, windows and validate_every must be >= 1")
        if not (self.window_s > 0 and self.grad_clip > 0 and (self.output_scale is None or self.output_scale > 0)):
            raise ValueError("residual window_s, grad_clip and output_scale must be positive")
        if self.window_starts is None and self.observed:
            object.__setattr__(self, "window_starts", FREE)
        if not (isinstance(self.lr, float | int) and self.lr > 0):
            raise ValueError(f"lr must be positive, got {self.lr!r}")
        if self.activation not in ACTIVATION_NAMES:
            raise ValueError(f"activation must be one of {ACTIVATION_NAMES}, got {self.activation!r}")

    @classmethod
    def from_dict(cls, raw: dict) -> ResidualConfig:
        """A recorded config (a run written before the torch and rollout threads were two options recorded its
        rollout threads as ``threads``)."""
        raw = {k: v for k, v in raw.items() if k in cls.__dataclass_fields__}
        if "rollout_threads" not in raw and "threads" in raw:
            raw["rollout_threads"], raw["threads"] = raw.pop("threads"), 1
        return cls(**{**raw, "hidden": tuple(raw["hidden"])})


class Correction(nn.Module):
    """f_theta: the generalised force (N m, per joint) added to MuJoCo's, from q, q', the tendons' lengths and u,
    each scaled by the training data's spread; its output in units of each joint's force scale."""

    def __init__(self, nq: int, nv: int, ntendon: int, nu: int, hidden: tuple[int, ...], activation: str):
        super().__init__()
        width = nq + nv + ntendon + nu
        self.register_buffer("offset", torch.zeros(width, dtype=torch.float64))
        self.register_buffer("scale", torch.ones(width, dtype=torch.float64))
        self.register_buffer("force_scale", torch.ones(nv, dtype=torch.float64))
        self.net = mlp(width, nv, hidden, activation, out_gain=0.0).double()  # zero at the start: the prior

    def forward(self, qpos: torch.Tensor, qvel: torch.Tensor, lengths: torch.Tensor,
                ctrl: torch.Tensor) -> torch.Tensor:
        z = (torch.cat([qpos, qvel, lengths, ctrl], dim=-1) - self.offset) / self.scale
        return self.net(z) * self.force_scale


def rollout(records: stepping.MjRecords, correction: Correction, x0: torch.Tensor, ctrl: np.ndarray,
            steps: int) -> torch.Tensor:
    """(N, steps + 1, nq + nv) MuJoCo's states from (N, nq + nv) ``x0`` = (qpos, qvel) under (N, >= steps, nu)
    controls with the correction's force, each record's held (differentiable in x0 and the weights)."""
    records.begin(len(x0))
    nq = records.nq
    xs, x = [x0], x0
    for t in range(steps):
        u = torch.as_tensor(ctrl[:, t], dtype=x.dtype)
        force = correction(x[:, :nq], x[:, nq:], stepping.tendon_lengths(x[:, :nq], records), u)
        x = stepping.record_step(x, force, records, ctrl[:, t], label=t)
        xs.append(x)
    return torch.stack(xs, dim=1)


@dataclasses.dataclass(frozen=True)
class Windows:
    """The training windows: each trajectory cut on a fixed grid of ``length`` records."""

    trajectory: np.ndarray  # (W,) the trajectory each window is cut from
    start: np.ndarray  # (W,) its first record
    successor: np.ndarray  # (W,) the window that starts where it ends, or -1
    length: int
    every: int  # simulation steps per record


def grid(trajectories: int, records: int, length: int, every: int) -> Windows:
    """Windows of ``length`` records on a fixed grid of every trajectory of ``records`` records."""
    per = (records - 1) // length
    if per < 1:
        raise ValueError(f"a window of {length} records does not fit trajectories of {records} records")
    traj, start = np.divmod(np.arange(trajectories * per), per)
    successor = np.where(start + 1 < per, np.arange(trajectories * per) + 1, -1)
    return Windows(trajectory=traj, start=start * length, successor=successor, length=length, every=every)


@dataclasses.dataclass(frozen=True)
class ResidualFit:
    weights: dict[str, torch.Tensor]  # the best validated correction's
    history: tuple[tuple[int, float, float | None], ...]  # (step, train loss, validation RMSE where validated)
    best_step: int
    best_val: float
    continuity_rms: float | None  # rad: the free starts' last continuity gap, in q (None without free starts)
    output_scale: float  # the correction's unit, a fraction of each joint's RMS actuator force
    seconds: float
    stopped: str


class GradientError(ValueError):
    """A gradient that came out non-finite (one line naming the step and the window)."""


def _scales(records: stepping.MjRecords, q: np.ndarray, v: np.ndarray, u: np.ndarray,
            output_scale: float) -> dict[str, np.ndarray]:
    """The inputs' offsets and spreads, and each joint's force scale: ``output_scale`` of the RMS of the prior's
    actuator force over the training records (a sample of them)."""
    mj = records.mj
    flat_q, flat_v, flat_u = q.reshape(-1, mj.nq), v.reshape(-1, mj.nv), u.reshape(-1, mj.nu)
    pick = np.linspace(0, len(flat_q) - 1, min(len(flat_q), 2000)).astype(int)
    lengths, _ = records.tendons(flat_q[pick])
    d = mujoco.MjData(mj)
    forces = np.empty((len(pick), mj.nv))
    for k, i in enumerate(pick):
        d.qpos[:], d.qvel[:], d.ctrl[:] = flat_q[i], flat_v[i], flat_u[i]
        mujoco.mj_forward(mj, d)
        forces[k] = d.qfrc_actuator
    inputs = np.concatenate([flat_q[pick], flat_v[pick], lengths, flat_u[pick]], axis=-1)
    force = np.sqrt(np.mean(forces**2, axis=0))
    return {"offset": inputs.mean(0), "scale": np.maximum(inputs.std(0), 1e-6),
            "force_scale": output_scale * np.maximum(force, FORCE_FLOOR * force.max() + 1e-9)}


def _starts(mj: mujoco.MjModel, ds: Dataset, cfg: ResidualConfig, windows: Windows, arrays: dict[str, np.ndarray],
            ctrl: np.ndarray) -> np.ndarray:
    """(W, nq + nv) each window's initial state: recorded, or, from observations, the state whose rollout through
    the prior best fits the window's observed angles (``estimate.fit_mujoco_start``, from the smoother's guess),
    so that a window's error starts as the prior's, not as the smoother's."""
    t, s = windows.trajectory, windows.start
    if not cfg.observed:
        q0, v0 = constraints.project(mj, constraints.reduction(mj), arrays["q"][t, s], arrays["qdot"][t, s])
        return np.concatenate([q0, v0], axis=-1)
    span = s[:, None] + np.arange(windows.length + 1)
    target, u = arrays[Q_OBS][t[:, None], span], ctrl[t[:, None], span]
    q0, v0 = sensors.estimate_state(target[:, : sensors.STATE_WINDOW], ds.dt)
    layout = simulate.state_layout(mj)

    def roll(qpos: np.ndarray, qvel: np.ndarray, rows: np.ndarray) -> np.ndarray:
        states = floors.mujoco_rollout(mj, qpos, qvel, u[rows], windows.every, threads=cfg.rollout_threads)
        return states[..., slice(*layout["qpos"])]

    q0, v0 = estimate.fit_mujoco_start(mj, roll, target, q0, v0, iterations=START_ITERATIONS)
    return np.concatenate([q0, v0], axis=-1)


@dataclasses.dataclass
class _Training:
    """What the optimiser steps on: the training windows, their starts, the correction and the scales."""

    windows: Windows
    target: np.ndarray  # (N, T, nq) the recorded (or observed) q the windows are cut from
    ctrl: np.ndarray  # (N, T, nu)
    starts: StartParameters  # each window's initial state (a parameter from free starts)
    q_scale: torch.Tensor  # (nq,) of the angles, the loss's units
    prior_val: float  # the prior's own validation RMSE (the correction starts at zero)
    output_scale: float


def _prepare(prior: Prior, ds: Dataset, cfg: ResidualConfig, records: stepping.MjRecords, correction: Correction,
             validate: Callable[[Correction], float]) -> _Training:
    """The windows of the training split, their starts, and the correction's scales (its unit from the prior's own
    validation error unless given)."""
    mj = prior.mj
    keys = cfg.reads
    count = min(cfg.train_trajectories or ds.trajectories("train"), ds.trajectories("train"))
    arrays = ds.read("train", keys, trajectories=slice(0, count))
    target, ctrl = (arrays[Q_OBS], arrays[CTRL_OBS]) if cfg.observed else (arrays["q"], arrays["ctrl"])
    length = max(1, round(cfg.window_s / ds.dt))
    windows = grid(len(target), target.shape[1], length, int(ds.attrs["record_every"]))
    x0 = _starts(mj, ds, cfg, windows, arrays, ctrl)
    q_all, v_all = (sensors.smoothed_states(target, ds.dt) if cfg.observed else (arrays["q"], arrays["qdot"]))
    q_scale = torch.as_tensor(np.maximum(target.reshape(-1, mj.nq).std(0), 1e-6))
    prior_val = validate(correction)  # the untrained correction is zero: the prior's own error
    output_scale = cfg.output_scale
    if output_scale is None:
        relative = prior_val / float(torch.sqrt(torch.mean(q_scale**2)))
        output_scale = float(np.clip(relative, *OUTPUT_SCALE_RANGE)) if np.isfinite(relative) else 1.0
    for name, value in _scales(records, q_all, v_all, ctrl, output_scale).items():
        getattr(correction, name).copy_(torch.as_tensor(value))
    x_scale = torch.cat([q_scale, torch.as_tensor(np.maximum(v_all.reshape(-1, mj.nv).std(0), 1e-6))])
    # The starts in units of the state's spread, so that their learning rate is one number for every joint.
    starts = StartParameters(torch.as_tensor(x0), x_scale)
    starts.table.requires_grad_(cfg.free_starts)
    return _Training(windows, target, ctrl, starts, q_scale, prior_val, output_scale)


def fit(prior: Prior, ds: Dataset, cfg: ResidualConfig, validate: Callable[[Correction], float],
        records: stepping.MjRecords, progress: Callable[[Epoch], None] | None = None) -> ResidualFit:
    """Trains the correction on ``ds``'s train split (see the module's docstring), stepping ``prior`` through
    ``records``; ``validate`` gives a correction's validation rollout RMSE, and the best validated weights are
    kept.

    Raises:
        GradientError: a non-finite gradient, naming the step and the window.
    """
    before = torch.get_num_threads()
    torch.set_num_threads(cfg.threads)  # a few windows through a small MLP: more threads only spin beside MuJoCo's
    try:
        t_start = time.perf_counter()
        torch.manual_seed(cfg.seed)
        gen = np.random.default_rng(cfg.seed)
        mj = prior.mj
        correction = Correction(mj.nq, mj.nv, mj.ntendon, mj.nu, cfg.hidden, cfg.activation)
        data = _prepare(prior, ds, cfg, records, correction, validate)
        return _steps(cfg, data, correction, records, validate, gen, progress, t_start)
    finally:
        torch.set_num_threads(before)


def _loss(cfg: ResidualConfig, data: _Training, correction: Correction, records: stepping.MjRecords,
          idx: np.ndarray) -> tuple[torch.Tensor, float | None]:
    """The output error of the windows ``idx`` from their starts, and, from free starts, the continuity term to the
    windows that follow them (with its q part's RMS gap in rad)."""
    nq, w = records.nq, data.windows
    t, s = w.trajectory[idx], w.start[idx]
    span = s[:, None] + np.arange(w.length + 1)
    records.labels = [f"trajectory {a} from record {b}" for a, b in zip(t, s, strict=True)]
    starts = data.starts.all()
    pred = rollout(records, correction, starts[idx], data.ctrl[t[:, None], span], w.length)
    truth = torch.as_tensor(data.target[t[:, None], span[:, 1:]])
    loss = torch.mean(((pred[:, 1:, :nq] - truth) / data.q_scale) ** 2)
    gap = None
    if cfg.free_starts:
        succ = w.successor[idx]
        has = succ >= 0
        if has.any():
            diff = (pred[has, -1] - starts[succ[has]]) / data.starts.scale
            loss = loss + cfg.continuity_weight * torch.mean(diff**2)
            gap = float(torch.sqrt(torch.mean((diff.detach()[:, :nq] * data.q_scale) ** 2)))
    return loss, gap


def _steps(cfg: ResidualConfig, data: _Training, correction: Correction, records: stepping.MjRecords,
           validate: Callable[[Correction], float], gen: np.random.Generator,
           progress: Callable[[Epoch], None] | None, t_start: float) -> ResidualFit:
    """The optimiser's steps, validating every ``validate_every`` and keeping the best weights."""
    free = cfg.free_starts
    params = list(correction.parameters()) + ([data.starts.table] if free else [])
    groups = [{"params": list(correction.parameters()), "lr": cfg.lr}]
    if free:
        groups.append({"params": [data.starts.table], "lr": cfg.start_learning_rate})
    opt = torch.optim.Adam(groups)
    sched = cosine_schedule(opt, total_steps=cfg.steps, lr=1.0, lr_final=FINAL_LR_FRACTION)
    best_val, best_step = data.prior_val, 0
    best = {k: v.clone() for k, v in correction.state_dict().items()}
    history: list[tuple[int, float, float | None]] = []
    gap = None
    count = len(data.windows.start)
    for step in range(1, cfg.steps + 1):
        idx = gen.choice(count, size=min(cfg.windows, count), replace=False)
        loss, step_gap = _loss(cfg, data, correction, records, idx)
        gap = step_gap if step_gap is not None else gap
        opt.zero_grad()
        try:
            loss.backward()
        except stepping.NonFinite as err:
            raise GradientError(f"residual: a non-finite gradient at step {step}: {err}") from None
        bad = [p for p in params if p.grad is not None and not torch.isfinite(p.grad).all()]
        if bad or not torch.isfinite(loss):
            raise GradientError(f"residual: a non-finite loss or gradient at step {step}, windows "
                                f"{'; '.join(records.labels)}")
        torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
        opt.step()
        sched.step()
        val = None
        if step % cfg.validate_every == 0 or step == cfg.steps:
            val = validate(correction)
            if val < best_val:
                best_val, best_step = val, step
                best = {k: v.clone() for k, v in correction.state_dict().items()}
        history.append((step, loss.item(), val))
        if progress is not None:
            progress(Epoch(epoch=step, train_loss=history[-1][1], val_rollout_rmse=val))
    return ResidualFit(weights=best, history=tuple(history), best_step=best_step, best_val=best_val,
                       continuity_rms=gap, output_scale=data.output_scale, seconds=time.perf_counter() - t_start,
                       stopped=f"completed {cfg.steps} steps")
