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
from pipeline.learners.config import ACTIVATION_NAMES
from pipeline.learners.mlp import mlp
from pipeline.options import option
from pipeline.records.run import OBSERVATION_MODES
from pipeline.runs import estimate
from pipeline.sim import constraints, floors, simulate, stepping
from pipeline.training.config import FREE_START_LR, VAL_HORIZON_S, VAL_TRAJECTORIES, WINDOW_STARTS

# The windows' starts fitted through the prior: from the smoother's guess Gauss-Newton has converged in two
# iterations (the fit's error then moves in its third digit); every iteration is 2n + 2 rollouts of every window.
START_ITERATIONS = 2
OUTPUT_SCALE_RANGE = (1e-3, 1.0)  # the default unit's bounds: a prior exact to the noise, one off by its whole size
FORCE_FLOOR = 1e-3  # of the largest joint's force scale: a joint the actuators barely reach still gets a scale


@dataclasses.dataclass(frozen=True)
class ResidualConfig:
    """How the residual is trained."""

    # Each step costs MuJoCo (1 + 2 nv + nv) rollouts of every window's records (the finite differences):
    # its budget is counted in steps of its own, as sysid's is in iterations.
    steps: int = option(150, help="residual: optimiser steps", flag="residual-steps")
    windows: int = option(8, help="residual: windows per optimiser step", flag="residual-windows")
    # Each window's start is fitted before training (and, from observations, with it): a few dozen trajectories
    # keep every window visited several times within the budget.
    train_trajectories: int = option(32, help="the first this many trajectories of the train split (0: all)",
                                     cli=False)  # --train-trajectories
    # Forgione & Piga found windows of tens of records or more best; half a second holds a few of the
    # finger's periods at 100 Hz.
    window_s: float = option(0.5, help="residual: each training window's length (s)", flag="residual-window-s")
    lr: float | None = option(None, help="Adam's learning rate (residual: default 2e-3)", cli=False)  # --lr
    hidden: tuple[int, ...] = option((64, 64), help="hidden-layer widths", cli=False)  # --hidden
    # A prior is off by a force of about its relative error: a prior fitted to the data by a percent of the
    # actuators' force, one 40 % off by tens of percent. With the correction's unit at that size, Adam's first
    # steps (each of about the learning rate in every weight) move the rollout by about the prior's own error,
    # neither throwing it far from the prior's nor taking thousands of steps to reach the force it lacks.
    output_scale: float | None = option(None, help="residual: the correction's unit, a fraction of each joint's RMS "
                                                   "actuator force (default: the prior's validation RMSE over the "
                                                   "angles' spread)", flag="residual-output-scale")
    activation: str = option("tanh", help="the MLP's activation", choices=ACTIVATION_NAMES, cli=False)
    grad_clip: float = option(10.0, help="gradient norm clip", cli=False)  # --grad-clip
    # From observations, as every learner's: free starts (multiple shooting) by default, or the fitted ones held.
    window_starts: str | None = option(None, help="where each window starts", choices=WINDOW_STARTS,
                                       cli=False)  # --window-starts
    continuity_weight: float = option(1.0, help="free window starts: the continuity term's weight",
                                      cli=False)  # --continuity-weight
    # The starts are fitted by the prior before training: they move by a fraction of the state's spread, not
    # by the weights' steps.
    start_lr: float | None = option(None, help="free window starts: Adam's learning rate of the starts, in units "
                                               "of the state's scale", cli=False)  # --start-lr
    validate_every: int = option(25, help="residual: validate (and keep the best weights) every this many steps",
                                 flag="residual-validate-every")
    observations: str = option(OBSERVATION_MODES[0], help="what it is trained on", choices=OBSERVATION_MODES,
                               cli=False)  # --observations
    prior: str | None = option(None, help="the MJCF rolled out", cli=False)  # --prior
    seed: int = option(0, help="of the weights and the windows", cli=False)  # --seed
    threads: int = option(0, help="rollout threads (0: all cores)", cli=False)  # --threads
    val_trajectories: int = option(VAL_TRAJECTORIES, help="validation rollouts", cli=False)  # --val-trajectories
    val_horizon_s: float = option(VAL_HORIZON_S, help="validation rollout horizon (s)", cli=False)  # --val-horizon-s

    DEFAULT_LR = 2e-3

    def __post_init__(self) -> None:
        if self.prior is not None:
            object.__setattr__(self, "prior", str(self.prior))
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        if self.observations not in OBSERVATION_MODES:
            raise ValueError(f"observations must be one of {OBSERVATION_MODES}, got {self.observations!r}")
        if min(self.steps, self.windows, self.validate_every, self.val_trajectories) < 1 or self.train_trajectories < 0:
            raise ValueError("residual steps, windows, validate_every and val_trajectories must be >= 1, "
                             "train_trajectories >= 0")
        if not (self.window_s > 0 and self.val_horizon_s > 0 and self.grad_clip > 0
                and (self.output_scale is None or self.output_scale > 0) and self.continuity_weight >= 0):
            raise ValueError("residual window_s, val_horizon_s, grad_clip and output_scale must be positive, "
                             "continuity_weight >= 0")
        if self.window_starts is None and self.observations == "q":
            object.__setattr__(self, "window_starts", "free")
        if self.window_starts not in (None, *WINDOW_STARTS):
            raise ValueError(f"window_starts must be one of {WINDOW_STARTS}, got {self.window_starts!r}")
        if self.lr is not None and not self.lr > 0:
            raise ValueError(f"lr must be positive, got {self.lr}")
        if self.start_lr is not None and not self.start_lr > 0:
            raise ValueError(f"start_lr must be positive, got {self.start_lr}")
        if self.activation not in ACTIVATION_NAMES:
            raise ValueError(f"activation must be one of {ACTIVATION_NAMES}, got {self.activation!r}")

    @property
    def learning_rate(self) -> float:
        return self.DEFAULT_LR if self.lr is None else self.lr

    @property
    def start_learning_rate(self) -> float:
        return FREE_START_LR if self.start_lr is None else self.start_lr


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
    if cfg.observations != "q":
        q0, v0 = constraints.project(mj, constraints.reduction(mj), arrays["q"][t, s], arrays["qdot"][t, s])
        return np.concatenate([q0, v0], axis=-1)
    span = s[:, None] + np.arange(windows.length + 1)
    target, u = arrays["q_obs"][t[:, None], span], ctrl[t[:, None], span]
    q0, v0 = sensors.estimate_state(target[:, : sensors.STATE_WINDOW], ds.dt)
    layout = simulate.state_layout(mj)

    def roll(qpos: np.ndarray, qvel: np.ndarray, rows: np.ndarray) -> np.ndarray:
        states = floors.mujoco_rollout(mj, qpos, qvel, u[rows], windows.every, threads=cfg.threads)
        return states[..., slice(*layout["qpos"])]

    q0, v0 = estimate.fit_mujoco_start(mj, roll, target, q0, v0, iterations=START_ITERATIONS)
    return np.concatenate([q0, v0], axis=-1)


def fit(prior_xml: str, ds: Dataset, cfg: ResidualConfig,
        validate: Callable[[Correction], float],
        progress: Callable[[dict], None] | None = None) -> ResidualFit:
    """Trains the correction on ``ds``'s train split (see the module's docstring); ``validate`` gives a
    correction's validation rollout RMSE, and the best validated weights are kept.

    Raises:
        GradientError: a non-finite gradient, naming the step and the window.
    """
    before = torch.get_num_threads()
    torch.set_num_threads(1)  # a few windows through a small MLP: more threads only spin beside MuJoCo's
    try:
        return _fit(prior_xml, ds, cfg, validate, progress)
    finally:
        torch.set_num_threads(before)


def _fit(prior_xml: str, ds: Dataset, cfg: ResidualConfig, validate: Callable[[Correction], float],
         progress: Callable[[dict], None] | None) -> ResidualFit:
    from pipeline.sim.models import from_xml

    t_start = time.perf_counter()
    torch.manual_seed(cfg.seed)
    gen = np.random.default_rng(cfg.seed)
    mj = from_xml(prior_xml)
    records = stepping.MjRecords(mj, int(ds.attrs["record_every"]), threads=cfg.threads)
    observed = cfg.observations == "q"
    keys = ["q_obs", "ctrl_obs"] if observed else ["q", "qdot", "ctrl"]
    count = min(cfg.train_trajectories or ds.trajectories("train"), ds.trajectories("train"))
    arrays = ds.read("train", keys, trajectories=slice(0, count))
    target, ctrl = (arrays["q_obs"], arrays["ctrl_obs"]) if observed else (arrays["q"], arrays["ctrl"])
    length = max(1, round(cfg.window_s / ds.dt))
    windows = grid(len(target), target.shape[1], length, int(ds.attrs["record_every"]))
    x0 = _starts(mj, ds, cfg, windows, arrays, ctrl)
    q_all, v_all = (sensors.smoothed_states(target, ds.dt) if observed else (arrays["q"], arrays["qdot"]))
    correction = Correction(mj.nq, mj.nv, mj.ntendon, mj.nu, cfg.hidden, cfg.activation)
    q_scale = torch.as_tensor(np.maximum(target.reshape(-1, mj.nq).std(0), 1e-6))
    prior_val = validate(correction)  # the untrained correction is zero: the prior's own error
    output_scale = cfg.output_scale
    if output_scale is None:
        relative = prior_val / float(torch.sqrt(torch.mean(q_scale**2)))
        output_scale = float(np.clip(relative, *OUTPUT_SCALE_RANGE)) if np.isfinite(relative) else 1.0
    for name, value in _scales(records, q_all, v_all, ctrl, output_scale).items():
        getattr(correction, name).copy_(torch.as_tensor(value))
    x_scale = torch.cat([q_scale, torch.as_tensor(np.maximum(v_all.reshape(-1, mj.nv).std(0), 1e-6))])
    free = observed and cfg.window_starts == "free"
    # The starts in units of the state's spread, so that their learning rate is one number for every joint.
    z0 = torch.as_tensor(x0) / x_scale
    scaled = nn.Parameter(z0.clone()) if free else z0
    params = list(correction.parameters()) + ([scaled] if free else [])
    groups = [{"params": list(correction.parameters()), "lr": cfg.learning_rate}]
    if free:
        groups.append({"params": [scaled], "lr": cfg.start_learning_rate})
    opt = torch.optim.Adam(groups)
    # Cosine decay of every group to a twentieth of its rate.
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda k: 0.05 + 0.95 * 0.5 * (1 + np.cos(np.pi * min(k, cfg.steps) / cfg.steps)))
    best_val, best_step, best = prior_val, 0, {k: v.clone() for k, v in correction.state_dict().items()}
    history: list[tuple[int, float, float | None]] = []
    gap = None
    for step in range(1, cfg.steps + 1):
        idx = gen.choice(len(windows.start), size=min(cfg.windows, len(windows.start)), replace=False)
        t, s = windows.trajectory[idx], windows.start[idx]
        span = s[:, None] + np.arange(length + 1)
        records.labels = [f"trajectory {a} from record {b}" for a, b in zip(t, s, strict=True)]
        starts = scaled * x_scale
        pred = rollout(records, correction, starts[idx], ctrl[t[:, None], span], length)
        truth = torch.as_tensor(target[t[:, None], span[:, 1:]])
        loss = torch.mean(((pred[:, 1:, : mj.nq] - truth) / q_scale) ** 2)
        if free:
            succ = windows.successor[idx]
            has = succ >= 0
            if has.any():
                diff = (pred[has, -1] - starts[succ[has]]) / x_scale
                loss = loss + cfg.continuity_weight * torch.mean(diff**2)
                gap = float(torch.sqrt(torch.mean((diff.detach()[:, : mj.nq] * q_scale) ** 2)))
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
            progress({"step": step, "train_loss": history[-1][1],
                      **({"val_rollout_rmse": val} if val is not None else {})})
    return ResidualFit(weights=best, history=tuple(history), best_step=best_step, best_val=best_val,
                       continuity_rms=gap, output_scale=output_scale, seconds=time.perf_counter() - t_start,
                       stopped=f"completed {cfg.steps} steps")
