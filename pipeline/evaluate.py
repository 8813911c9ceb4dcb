"""Evaluation of every trained run in a runs folder against the MuJoCo ground truth.

The pure core works on arrays: per-trajectory errors and their summaries, MuJoCo's energy and
power at predicted states, the power balance, identified against true parameters, and the
markdown report generated from ``results.json``. ``evaluate_runs`` is the one entry point that
reads run folders and the dataset, rolls every model out, and writes ``results.json``,
``results.md`` and ``figures/*.png`` into the runs folder.

Conventions of ``results.json``: times in s, angles in rad, momenta in N m s (hinges); a summary
is ``{median, mean, q25, q75, iqr, diverged, n}`` over trajectories; ``null`` stands for a
non-finite number (a diverged rollout counts as infinitely wrong), and a missing key means the
metric does not apply.
"""

from __future__ import annotations

import collections
import dataclasses
import datetime
import json
import math
import os
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import torch
from mujoco import rollout as mj_rollout

from pipeline import constraints, figures, learners, simulate
from pipeline.dataset import Dataset, sha256
from pipeline.excitation import KINDS as EXCITATION_KINDS
from pipeline.files import atomic_write_text
from pipeline.learners.physical import coupled_matrix, incidence_matrix
from pipeline.models import couplings, joint_parameters
from pipeline.train import CHECKPOINT, RUN_JSON, check_compatible, load_learner

RESULTS_JSON = "results.json"
RESULTS_MD = "results.md"
FIGURES_DIR = "figures"
SCHEMA_VERSION = 1

PLAIN = ("nn", "node")  # no physical structure
HAMILTONIAN = ("hnn", "phnn", "structured", "structured_physical")
MODEL_ORDER = (*PLAIN, *HAMILTONIAN)  # tables and figures list models in this order
REFERENCE_HORIZON_S = 5.0  # main comparison horizon (ratio column, targets)
PAPER_HORIZON_S = 10.0  # the paper protocol's comparison horizon
# The project's targets (best Hamiltonian median q RMSE over the reference's): at most 0.5x the best
# plain model at 5 s on the finger and the hand; at most 0.2x the paper-style nn at 10 s under the
# paper's protocol (the paper itself reports 0.83x).
TARGET_RATIO = 0.5
PAPER_TARGET_RATIO = 0.2
CONSERVATIVE_ENERGY_TARGET = 1e-3  # hnn's relative energy error after ~100 periods without damping
PERTURBATION = 1e-6  # rad and rad/s added to each independent coordinate for the sensitivity floor
ENERGY_FLOOR = 1e-3  # relative energy error divides by max(|H|, this * the trajectory's peak |H|)
GROWTH_POINTS = 40  # log-spaced prefix lengths of the error-growth curves in results.json
STATE_LIMIT = 1e8  # predicted |q| or |p| beyond this is treated as diverged (MuJoCo is not asked)


# ----------------------------------------------------------------------------- pure metrics


def per_trajectory_errors(pred: np.ndarray, truth: np.ndarray) -> dict[str, np.ndarray]:
    """RMSE and MAE over time of each trajectory, per coordinate and over all coordinates.

    Args:
        pred: (N, T, n) predicted values (rad for q, N m s for p).
        truth: (N, T, n) recorded values, same units.

    Returns:
        ``rmse`` and ``mae`` (N,) over time and coordinates; ``rmse_joints`` and ``mae_joints``
        (N, n) over time. A non-finite prediction gives ``inf`` (diverged).
    """
    pred, truth = np.asarray(pred, dtype=float), np.asarray(truth, dtype=float)
    if pred.shape != truth.shape or pred.ndim != 3:
        raise ValueError(f"expected pred and truth of the same shape (N, T, n), got {pred.shape} and {truth.shape}")
    err = pred - truth
    err = np.where(np.isfinite(err), err, np.inf)
    with np.errstate(over="ignore", invalid="ignore"):
        sq, ab = err**2, np.abs(err)
        return {"rmse": np.sqrt(sq.mean(axis=(1, 2))), "mae": ab.mean(axis=(1, 2)),
                "rmse_joints": np.sqrt(sq.mean(axis=1)), "mae_joints": ab.mean(axis=1)}


def quantile(values: np.ndarray, q: float | Sequence[float], axis: int | None = None) -> np.ndarray:
    """Linear-interpolation quantiles (numpy's default) that count non-finite values as ``inf``.

    numpy's own interpolation turns ``a + 0 * (inf - a)`` into NaN; here a diverged trajectory is
    the worst one, never missing. Returns the shape of ``np.quantile``.
    """
    v = np.asarray(values, dtype=float)
    v = np.where(np.isfinite(v), v, np.inf)
    if axis is None:
        v, axis = v.reshape(-1), 0
    v = np.sort(v, axis=axis)  # inf sorts last
    n = v.shape[axis]
    out = []
    for qi in np.atleast_1d(q):
        pos = float(qi) * (n - 1)
        lo = int(math.floor(pos))
        g = pos - lo
        a, b = np.take(v, lo, axis=axis), np.take(v, min(lo + 1, n - 1), axis=axis)
        with np.errstate(invalid="ignore"):
            out.append(np.where((g == 0) | (a == b), a, a + g * (b - a)))
    return out[0] if np.ndim(q) == 0 else np.stack(out)


def summarize(values: Iterable[float]) -> dict[str, float | int]:
    """Median (the paper's statistic), mean and interquartile range over trajectories.

    Args:
        values: (N,) one number per trajectory; non-finite means diverged and counts as ``inf``.

    Returns:
        ``median``, ``mean``, ``q25``, ``q75``, ``iqr`` (= q75 - q25), ``diverged`` (count) and ``n``.
    """
    v = np.asarray(list(values) if not isinstance(values, np.ndarray) else values, dtype=float).reshape(-1)
    if v.size == 0:
        raise ValueError("cannot summarize an empty set of trajectories")
    bad = ~np.isfinite(v)
    v = np.where(bad, np.inf, v)
    q25, median, q75 = (float(x) for x in quantile(v, [0.25, 0.5, 0.75]))
    iqr = q75 - q25 if math.isfinite(q75) else math.inf
    return {"median": median, "mean": float(v.mean()), "q25": q25, "q75": q75, "iqr": iqr,
            "diverged": int(bad.sum()), "n": int(v.size)}


def relative_energy_error(h_pred: np.ndarray, h_true: np.ndarray, floor: float = ENERGY_FLOOR) -> np.ndarray:
    """|H(pred) - H(truth)| / |H(truth)| at every instant.

    The denominator is floored at ``floor`` times each trajectory's peak |H(truth)|, so that a
    trajectory passing through (or coming to rest at) zero energy does not divide by zero.

    Args:
        h_pred: (N, T) MuJoCo's total energy at the predicted states (J).
        h_true: (N, T) the same at the true states (J).

    Returns:
        (N, T) dimensionless error; ``inf`` where the prediction is non-finite.
    """
    h_pred, h_true = np.asarray(h_pred, dtype=float), np.asarray(h_true, dtype=float)
    scale = np.maximum(np.abs(h_true), floor * np.max(np.abs(h_true), axis=-1, keepdims=True))
    diff = np.abs(h_pred - h_true)
    diff = np.where(np.isfinite(diff), diff, np.inf)
    out = np.where(diff == 0, 0.0, np.inf)
    np.divide(diff, scale, out=out, where=scale > 0)
    return out


def power_balance(total: np.ndarray, power_in: np.ndarray, power_out: np.ndarray,
                  dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Residual of dH/dt = q'^T tau_ext - q'^T B q' at the interior record instants.

    Args:
        total: (N, T) total energy H (J) at the record instants.
        power_in: (N, T) q'^T tau_ext (W), the actuators' power.
        power_out: (N, T) q'^T B q' (W), the dampers' dissipated power.
        dt: record interval (s).

    Returns:
        residual and dH/dt (central differences), each (N, T - 2), at instants 1 .. T - 2 (W).
    """
    total = np.asarray(total, dtype=float)
    with np.errstate(invalid="ignore", over="ignore"):
        dhdt = (total[:, 2:] - total[:, :-2]) / (2.0 * dt)
        residual = dhdt - (power_in[:, 1:-1] - power_out[:, 1:-1])
    return residual, dhdt


def normalised_rms(residual: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """RMS over time of ``residual`` over RMS of ``reference``, per trajectory (N,); inf if non-finite."""
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        num = np.sqrt(np.mean(np.where(np.isfinite(residual), residual, np.inf) ** 2, axis=-1))
        den = np.sqrt(np.mean(reference**2, axis=-1))
        out = num / den
    return np.where(np.isfinite(out), out, np.where(num == 0, 0.0, np.inf))


def normalised_rmse(pred: np.ndarray, truth: np.ndarray) -> float:
    """sqrt(mean over coordinates of MSE_j / Var_j(truth)) for (S, d) samples; coordinates of zero variance skipped."""
    pred, truth = np.asarray(pred, dtype=float), np.asarray(truth, dtype=float)
    var = truth.var(axis=0)
    keep = var > 0
    if not keep.any():
        return math.nan
    with np.errstate(over="ignore", invalid="ignore"):
        mse = np.mean((pred - truth) ** 2, axis=0)
        value = float(np.sqrt(np.mean(mse[keep] / var[keep])))
    return value if math.isfinite(value) else math.inf


def prefix_rmse(pred: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """RMSE over records 1..k for every k, per trajectory: (N, T, n) -> (N, T - 1); inf once diverged."""
    err = np.asarray(pred, dtype=float)[:, 1:] - np.asarray(truth, dtype=float)[:, 1:]
    with np.errstate(over="ignore", invalid="ignore"):
        sq = np.where(np.isfinite(err), err, np.inf) ** 2
        cum = np.cumsum(sq.mean(axis=-1), axis=1)
    return np.sqrt(cum / np.arange(1, cum.shape[1] + 1))


def percent_error(identified: float, true: float) -> float | None:
    """Signed 100 (identified - true) / true; ``None`` when the true value is zero."""
    return None if true == 0 else 100.0 * (identified - true) / true


# ----------------------------------------------------------------------------- horizons and selection


@dataclasses.dataclass(frozen=True)
class Horizon:
    """A prediction horizon: ``steps`` records of ``dt`` after the initial state."""

    label: str  # the requested value, e.g. "5s"
    requested_s: float
    steps: int
    seconds: float  # steps * dt, after clipping
    clipped: bool  # the trajectories are shorter than requested
    for_targets: bool  # added because a target needs it, not requested

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def horizon_label(seconds: float) -> str:
    return f"{seconds:g}s"


def make_horizons(requested: Sequence[float], records: int, dt: float, *, extra: Sequence[float] = ()) -> list[Horizon]:
    """Horizons in steps, clipped to trajectories of ``records`` samples (the initial one included).

    Args:
        requested: horizons (s).
        records: samples per trajectory.
        dt: record interval (s).
        extra: horizons the targets need, added (and flagged) when not requested.
    """
    out, seen = [], set()
    for value, for_targets in [*((float(h), False) for h in requested), *((float(h), True) for h in extra)]:
        if value in seen:
            continue
        seen.add(value)
        wanted = max(1, round(value / dt))
        steps = min(wanted, records - 1)
        out.append(Horizon(label=horizon_label(value), requested_s=value, steps=steps, seconds=steps * dt,
                           clipped=wanted > steps, for_targets=for_targets))
    return sorted(out, key=lambda h: h.requested_s)


def select_trajectories(kinds: Sequence[str], excitation: Sequence[str] | None, max_trajectories: int | None,
                        split: str) -> np.ndarray:
    """Indices of the trajectories whose excitation kind is in ``excitation`` (all if None), the first ``max``.

    Raises:
        ValueError: no trajectory of those kinds.
    """
    idx = [i for i, k in enumerate(kinds) if excitation is None or k in excitation]
    if not idx:
        have = dict(collections.Counter(kinds))
        raise ValueError(f"split {split!r} has no trajectories of excitation {list(excitation or [])}: it has {have}")
    return np.array(idx[:max_trajectories] if max_trajectories else idx, dtype=int)


# ----------------------------------------------------------------------------- MuJoCo energy and power


@dataclasses.dataclass(frozen=True)
class Motion:
    """States in a run's coordinates with MuJoCo's energy and power at each, all (N, T[, n])."""

    q: np.ndarray  # rad
    p: np.ndarray  # N m s
    kinetic: np.ndarray  # J
    potential: np.ndarray  # J (gravity and springs)
    power_in: np.ndarray  # W, q'^T qfrc_actuator
    power_out: np.ndarray  # W, q'^T B q' = -q'^T qfrc_damper (joint and tendon dampers)

    @property
    def total(self) -> np.ndarray:
        return self.kinetic + self.potential


class Mechanics:
    """MuJoCo's energy and power at states given in a run's coordinates (q, p).

    In independent coordinates qpos = phi(q_ind) (q = A q_ind for the affine equalities here)
    and qvel = J (J^T M J)^-1 p_ind with J = d qpos / d q_ind and M = M(qpos) from ``mj_fullM``;
    in full coordinates qvel = M(q)^-1 p.
    """

    def __init__(self, mj: mujoco.MjModel, reduced: bool):
        movable = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
        if mj.nq != mj.nv or any(int(t) not in movable for t in mj.jnt_type):
            raise ValueError("evaluation supports hinge and slide joints only (nq == nv)")
        if not mj.opt.enableflags & int(mujoco.mjtEnableBit.mjENBL_ENERGY):
            raise ValueError("the model must have energy enabled (mjENBL_ENERGY)")
        self.mj, self.data = mj, mujoco.MjData(mj)
        self.red = constraints.reduction(mj)
        self.reduced = reduced and not self.red.is_trivial
        self.constant_mass = simulate.mass_is_constant(mj)

    def qpos(self, q: np.ndarray) -> np.ndarray:
        """(S, n) coordinates -> (S, nq) joint positions on the equality manifold."""
        if not self.reduced:
            return np.array(q, dtype=float)
        mj = self.mj
        qpos = np.zeros((len(q), mj.nq))
        qpos[:, mj.jnt_qposadr[self.red.independent]] = q
        for follower, leader, c in self.red.dependent:
            x = qpos[:, mj.jnt_qposadr[leader]] if leader >= 0 else np.zeros(len(q))
            qpos[:, mj.jnt_qposadr[follower]] = np.polynomial.polynomial.polyval(x, c)
        return qpos

    def _mass(self, qpos: np.ndarray) -> np.ndarray:
        """(S, nv, nv) M(qpos); only the position stages it depends on are computed."""
        mj, data = self.mj, self.data
        out = np.empty((len(qpos), mj.nv, mj.nv))
        for s in range(1 if self.constant_mass else len(qpos)):
            data.qpos[:] = qpos[s]
            mujoco.mj_kinematics(mj, data)
            mujoco.mj_comPos(mj, data)
            mujoco.mj_crb(mj, data)
            mujoco.mj_fullM(mj, data, out[s])
        if self.constant_mass:
            out[1:] = out[0]
        return out

    def full_state(self, q: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(S, n) coordinates and momenta -> (S, nq) qpos and (S, nv) qvel (rad, rad/s)."""
        qpos = self.qpos(q)
        mass = self._mass(qpos) if len(qpos) else np.empty((0, self.mj.nv, self.mj.nv))
        if not self.reduced:
            return qpos, np.linalg.solve(mass, p[..., None])[..., 0]
        jac, _ = constraints.jacobian(self.mj, self.red, qpos, np.zeros((len(qpos), self.mj.nv)))
        reduced_mass = np.einsum("sji,sjk,skl->sil", jac, mass, jac)
        v_ind = np.linalg.solve(reduced_mass, p[..., None])
        return qpos, (jac @ v_ind)[..., 0]

    def motion(self, q: np.ndarray, p: np.ndarray, ctrl: np.ndarray) -> Motion:
        """Energies and port powers along (N, T, n) states under (N, T, m) recorded controls.

        The power at record t uses the mean of the controls held before and after t (ctrl[t-1]
        and ctrl[t]): the central difference of H at t spans both intervals, and the actuator
        force is linear in the control.
        """
        N, T, n = q.shape
        flat_q, flat_p = q.reshape(-1, n).astype(float), p.reshape(-1, n).astype(float)
        both = np.concatenate([flat_q, flat_p], axis=-1)
        valid = np.isfinite(both).all(-1) & (np.abs(both).max(-1, initial=0) < STATE_LIMIT)
        effective = ctrl.astype(float).copy()
        effective[:, 1:] = 0.5 * (ctrl[:, :-1] + ctrl[:, 1:])
        u = effective.reshape(N * T, -1)
        out = np.full((4, N * T), np.nan)
        idx = np.flatnonzero(valid)
        qpos, qvel = self.full_state(flat_q[idx], flat_p[idx])
        mj, data = self.mj, self.data
        for k, s in enumerate(idx):
            data.qpos[:], data.qvel[:] = qpos[k], qvel[k]
            if mj.nu:
                data.ctrl[:] = u[s]
            mujoco.mj_forward(mj, data)
            out[0, s], out[1, s] = data.energy[1], data.energy[0]
            out[2, s] = qvel[k] @ data.qfrc_actuator
            out[3, s] = -(qvel[k] @ data.qfrc_damper)
        kin, pot, pin, pout = (row.reshape(N, T) for row in out)
        return Motion(q=q, p=p, kinetic=kin, potential=pot, power_in=pin, power_out=pout)


# ----------------------------------------------------------------------------- MuJoCo floors


def alternative_integrator(mj: mujoco.MjModel) -> mujoco.mjtIntegrator:
    """implicitfast for a model that uses RK4 (this project's), RK4 otherwise."""
    rk4 = mujoco.mjtIntegrator.mjINT_RK4
    return mujoco.mjtIntegrator.mjINT_IMPLICITFAST if int(mj.opt.integrator) == int(rk4) else rk4


def with_integrator(xml: str, integrator: mujoco.mjtIntegrator | None = None) -> mujoco.MjModel:
    """A compiled model with energy enabled and, optionally, another integrator."""
    mj = mujoco.MjModel.from_xml_string(xml)
    mj.opt.enableflags |= int(mujoco.mjtEnableBit.mjENBL_ENERGY)
    if integrator is not None:
        mj.opt.integrator = int(integrator)
    return mj


def perturb(mj: mujoco.MjModel, qpos: np.ndarray, qvel: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray]:
    """Adds ``eps`` (rad, rad/s) to every independent joint, then sets dependent joints from the equalities."""
    red = constraints.reduction(mj)
    qpos, qvel = qpos.copy(), qvel.copy()
    qpos[:, mj.jnt_qposadr[red.independent]] += eps
    qvel[:, mj.jnt_dofadr[red.independent]] += eps
    pairs = [constraints.project(mj, red, a, b) for a, b in zip(qpos, qvel, strict=True)]
    return np.array([a for a, _ in pairs]).reshape(qpos.shape), np.array([b for _, b in pairs]).reshape(qvel.shape)


def mujoco_rollout(mj: mujoco.MjModel, qpos0: np.ndarray, qvel0: np.ndarray, ctrl: np.ndarray, record_every: int,
                   *, threads: int | None = None) -> dict[str, np.ndarray]:
    """MuJoCo rolled out as the dataset was made, annotated like the dataset.

    Every trajectory starts with a zero constraint warm start, so the result does not depend on
    the thread count or on which trajectory a thread ran before (the generator's rollouts carry
    the warm start over, which moves the soft equality's solution at the rounding level).

    Args:
        mj: the model (its integrator and timestep are used).
        qpos0: (N, nq) initial joint positions; qvel0: (N, nv) initial velocities.
        ctrl: (N, T, nu) controls at the record instants, each held for ``record_every`` steps.
        record_every: simulation steps per record.
        threads: rollout threads (default: one per core, at most N).

    Returns:
        The dataset's arrays (q, p, q_ind, p_ind, energies, ...) at the T record instants.
    """
    nthread = max(1, min(threads or os.cpu_count() or 1, len(qpos0)))
    datas = [mujoco.MjData(mj) for _ in range(nthread)]
    state0 = simulate.initial_states(mj, qpos0, qvel0)
    full, _ = mj_rollout.rollout(mj, datas, state0, simulate.full_rate_controls(ctrl, record_every),
                                 initial_warmstart=np.zeros((len(state0), mj.nv)), persistent_pool=False)
    states = np.concatenate([state0[:, None], full[:, record_every - 1 :: record_every]], axis=1)
    return simulate.annotate(mj, mujoco.MjData(mj), states, ctrl, constraints.reduction(mj))


def mujoco_floor(xml: str, qpos0: np.ndarray, qvel0: np.ndarray, ctrl: np.ndarray, record_every: int,
                 keys: tuple[str, str], *, integrator: mujoco.mjtIntegrator | None = None, perturbation: float = 0.0,
                 threads: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(q, p), each (N, T, n) in the run coordinates ``keys``, of MuJoCo itself from the same
    initial states and controls, optionally with another integrator or a perturbed initial state.

    Args:
        xml: the dataset's MJCF.
        qpos0, qvel0: (N, nq), (N, nv) the recorded initial states.
        ctrl: (N, T, nu) the recorded controls.
        record_every: simulation steps per record.
        keys: the dataset arrays of q and p (``q_ind``, ``p_ind`` or ``q``, ``p``).
        integrator: ``None`` keeps the model's.
        perturbation: added to each independent coordinate's qpos (rad) and qvel (rad/s).
        threads: rollout threads.
    """
    mj = with_integrator(xml, integrator)
    if perturbation:
        qpos0, qvel0 = perturb(mj, qpos0, qvel0, perturbation)
    arrays = mujoco_rollout(mj, qpos0, qvel0, ctrl, record_every, threads=threads)
    return arrays[keys[0]], arrays[keys[1]]


def floor_rollouts(xml: str, qpos0: np.ndarray, qvel0: np.ndarray, ctrl: np.ndarray, record_every: int,
                   keys: tuple[str, str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The two floors by name: MuJoCo (a) with another integrator, (b) from an initial state
    perturbed by ``PERTURBATION``: the error the system's own sensitivity allows."""
    alt = alternative_integrator(with_integrator(xml))
    args = (xml, qpos0, qvel0, ctrl, record_every, keys)
    return {f"mujoco_{alt.name.removeprefix('mjINT_').lower()}": mujoco_floor(*args, integrator=alt),
            f"mujoco_perturbed_{PERTURBATION:g}": mujoco_floor(*args, perturbation=PERTURBATION)}


# ----------------------------------------------------------------------------- learned models


def _rollout_each(model: learners.Learner, x0: torch.Tensor, controls: torch.Tensor, dt: float) -> torch.Tensor:
    """Per-trajectory rollouts that keep what was predicted before a step fails (NaN after it)."""
    B, T = controls.shape[:2]
    out = torch.full((B, T + 1, x0.shape[1]), math.nan, dtype=x0.dtype, device=x0.device)
    for b in range(B):
        x = x0[b : b + 1]
        out[b, 0] = x[0]
        for t in range(T):
            try:
                x = model.step(x, controls[b : b + 1, t], dt)
            except RuntimeError:  # implicit midpoint's fixed point fails on a diverged state
                break
            out[b, t + 1] = x[0]
    return out


def model_rollout(model: learners.Learner, x0: np.ndarray, controls: np.ndarray, dt: float) -> np.ndarray:
    """A learner rolled out from (N, 2n) states under (N, T, m) recorded controls -> (N, T + 1, 2n) float64."""
    like = model.q_scale
    x = torch.as_tensor(x0, dtype=like.dtype, device=like.device)
    u = torch.as_tensor(controls, dtype=like.dtype, device=like.device)
    with torch.no_grad():  # Hamiltonian fields enable grad locally
        try:
            out = learners.rollout(model, x, u, dt)
        except RuntimeError:
            out = _rollout_each(model, x, u, dt)
    return out.detach().cpu().double().numpy()


def one_step_error(model: learners.Learner, x: np.ndarray, u: np.ndarray, xdot: np.ndarray,
                   batch: int = 8192) -> dict[str, float]:
    """Eq. 11's terms: normalised RMSE of the predicted q' and p' against the recorded ones.

    Args:
        x: (S, 2n) states; u: (S, m) controls; xdot: (S, 2n) recorded (q', p').

    Returns:
        ``qdot`` and ``pdot``: sqrt(mean over coordinates of MSE_j / Var_j), dimensionless.
    """
    like = model.q_scale
    parts = []
    with torch.no_grad():
        for lo in range(0, len(x), batch):
            xb = torch.as_tensor(x[lo : lo + batch], dtype=like.dtype, device=like.device)
            ub = torch.as_tensor(u[lo : lo + batch], dtype=like.dtype, device=like.device)
            parts.append(model.vector_field(xb, ub).detach().cpu().double().numpy())
    pred = np.concatenate(parts)
    n = x.shape[1] // 2
    return {"qdot": normalised_rmse(pred[:, :n], xdot[:, :n]), "pdot": normalised_rmse(pred[:, n:], xdot[:, n:])}


# ----------------------------------------------------------------------------- runs


@dataclasses.dataclass(frozen=True)
class Run:
    """A run folder with its ``run.json``."""

    name: str  # folder name
    path: Path
    record: dict

    @property
    def kind(self) -> str:
        return self.record["train_config"]["kind"]

    @property
    def physical(self) -> bool:
        return bool(self.record["train_config"].get("physical", False))

    @property
    def variant(self) -> str:
        """The kind, with ``_physical`` for the physically parametrised structured model."""
        return f"{self.kind}_physical" if self.physical else self.kind

    @property
    def family(self) -> str:
        return "plain" if self.kind in PLAIN else "hamiltonian"


def _order_key(name: str) -> tuple[int, str]:
    return (MODEL_ORDER.index(name) if name in MODEL_ORDER else len(MODEL_ORDER), name)


def discover_runs(runs_dir: Path, models: Sequence[str] | None = None) -> list[Run]:
    """Run folders (subfolders with a ``checkpoint.pt``) of ``runs_dir``, optionally only ``models``.

    Raises:
        ValueError: a missing folder, no runs, an unknown model folder, or a run without run.json.
    """
    runs_dir = Path(runs_dir)
    if not runs_dir.is_dir():
        raise ValueError(f"runs folder not found: {runs_dir}")
    found = sorted((p.name for p in runs_dir.iterdir() if (p / CHECKPOINT).is_file()), key=_order_key)
    if not found:
        raise ValueError(f"no runs in {runs_dir}: no subfolder has a {CHECKPOINT}")
    if models is not None:
        wanted = list(dict.fromkeys(models))
        unknown = [m for m in wanted if m not in found]
        if not wanted:
            raise ValueError(f"no model folders given: pass some of {found}, or none for all")
        if unknown:
            raise ValueError(f"unknown model folder(s) {unknown} in {runs_dir}: it has {found}")
        found = sorted(wanted, key=_order_key)
    runs = []
    for name in found:
        path = runs_dir / name
        if not (path / RUN_JSON).is_file():
            raise ValueError(f"{path} has a {CHECKPOINT} but no {RUN_JSON} (still training?): "
                             f"leave it out with --models")
        runs.append(Run(name=name, path=path, record=json.loads((path / RUN_JSON).read_text())))
    return runs


def common_dataset(runs: Sequence[Run], runs_dir: Path) -> tuple[Path, dict]:
    """The one dataset all runs were trained on: its resolved path and run.json provenance.

    Raises:
        ValueError: runs of different datasets or coordinates, a missing dataset file, or a file
            whose sha256 differs from the one trained on.
    """
    by_sha: dict[str, list[Run]] = collections.defaultdict(list)
    for run in runs:
        by_sha[run.record["dataset"]["sha256"]].append(run)
    if len(by_sha) > 1:
        groups = "; ".join(f"{', '.join(r.name for r in rs)}: {rs[0].record['dataset']['path']} (sha256 {sha[:12]})"
                           for sha, rs in by_sha.items())
        raise ValueError(f"runs in {runs_dir} were trained on different datasets ({groups}): "
                         f"evaluate each dataset's runs in its own folder or pass --models")
    coords = {tuple(r.record["dataset"]["coordinates"]) for r in runs}
    if len(coords) > 1:
        raise ValueError(f"runs in {runs_dir} use different coordinates {sorted(coords)}: "
                         f"their errors are not comparable")
    provenance = runs[0].record["dataset"]
    recorded = Path(provenance["path"])
    # A relative path was relative to where training ran: try here, then every folder above the runs.
    above = [] if recorded.is_absolute() else [d / recorded for d in Path(runs_dir).resolve().parents]
    candidates = [recorded, *above]
    path = next((c for c in candidates if c.is_file()), None)
    if path is None:
        raise ValueError(f"dataset {recorded} of the runs in {runs_dir} not found")
    digest = sha256(path)
    if digest != provenance["sha256"]:
        raise ValueError(f"dataset {path} changed since training: sha256 {digest[:12]}, runs trained on "
                         f"{provenance['sha256'][:12]}")
    return path, provenance


def _check_arguments(horizons_s, splits, excitation, max_trajectories) -> None:
    if not horizons_s or any(not (isinstance(h, int | float) and math.isfinite(h) and h > 0) for h in horizons_s):
        raise ValueError(f"horizons must be positive numbers of seconds, got {list(horizons_s)}")
    if not splits or any(s not in simulate.SPLITS for s in splits):
        raise ValueError(f"splits must be among {simulate.SPLITS}, got {list(splits)}")
    if excitation is not None:
        unknown = [k for k in excitation if k not in EXCITATION_KINDS]
        if not excitation or unknown:
            raise ValueError(f"unknown excitation kind(s) {unknown or list(excitation)}: "
                             f"expected some of {EXCITATION_KINDS}")
    if max_trajectories is not None and (not isinstance(max_trajectories, int) or max_trajectories < 1):
        raise ValueError(f"max_trajectories must be a positive integer, got {max_trajectories!r}")


# ----------------------------------------------------------------------------- per-split evaluation


def power_summary(motion: Motion, truth_dhdt: np.ndarray, steps: int, dt: float) -> dict[str, float | int] | None:
    """Normalised power-balance residual over instants 1 .. steps - 1, or None below 2 steps."""
    if steps < 2:  # a central difference needs instants on both sides
        return None
    window = slice(0, steps + 1)
    residual, _ = power_balance(motion.total[:, window], motion.power_in[:, window], motion.power_out[:, window], dt)
    return summarize(normalised_rms(residual, truth_dhdt[:, : steps - 1]))


def horizon_metrics(motion: Motion, truth: Motion, energy_error: np.ndarray, truth_dhdt: np.ndarray, h: Horizon,
                    joints: Sequence[str], dt: float) -> dict[str, Any]:
    """Every error metric of one source over one horizon (records 1..h.steps), summarised over trajectories.

    Args:
        motion, truth: the source's and the truth's states and energies, (N, T[, n]).
        energy_error: (N, T) ``relative_energy_error`` of the source.
        truth_dhdt: (N, T - 2) the truth's dH/dt, the power residual's normaliser.
        h: the horizon; joints: coordinate names; dt: record interval (s).
    """
    s = h.steps
    out: dict[str, Any] = {}
    for name, pred, true in (("q", motion.q, truth.q), ("p", motion.p, truth.p)):
        errs = per_trajectory_errors(pred[:, 1 : s + 1], true[:, 1 : s + 1])
        for stat in ("rmse", "mae"):
            out[f"{name}_{stat}"] = summarize(errs[stat])
            out[f"{name}_{stat}_joints"] = {j: summarize(errs[f"{stat}_joints"][:, k]) for k, j in enumerate(joints)}
    out["energy_error"] = summarize(energy_error[:, s])
    power = power_summary(motion, truth_dhdt, s, dt)
    if power is not None:
        out["power_residual"] = power
    return out


def _growth_indices(steps: int) -> np.ndarray:
    return np.unique(np.round(np.geomspace(1, steps, min(GROWTH_POINTS, steps))).astype(int))


@dataclasses.dataclass
class SplitResult:
    """One split's summary (for results.json) and the arrays its figures need."""

    record: dict[str, Any]
    figure_data: dict[str, Any]


def _rollouts(ds: Dataset, a: Mapping[str, np.ndarray], keys: tuple[str, ...], models: Mapping[str, learners.Learner],
              steps: int, mechanics: Mechanics) -> tuple[dict[str, Motion], dict[str, Motion], dict[str, float]]:
    """Every model and both MuJoCo floors rolled out over ``steps`` records: (models, floors, seconds)."""
    qk, pk = keys[:2]
    ctrl = a["ctrl"][:, : steps + 1]
    x0 = np.concatenate([a[qk][:, 0], a[pk][:, 0]], axis=-1)
    seconds: dict[str, float] = {}
    sources: dict[str, Motion] = {}
    for name, model in models.items():
        t0 = time.perf_counter()
        pred = model_rollout(model, x0, ctrl[:, :steps], ds.dt)
        seconds[name] = time.perf_counter() - t0
        n = pred.shape[-1] // 2
        sources[name] = mechanics.motion(pred[..., :n], pred[..., n:], ctrl)
    t0 = time.perf_counter()
    floors = floor_rollouts(ds.model_xml, a["q"][:, 0], a["qdot"][:, 0], ctrl, int(ds.attrs["record_every"]), (qk, pk))
    seconds["floors"] = time.perf_counter() - t0
    return sources, {name: mechanics.motion(q, p, ctrl) for name, (q, p) in floors.items()}, seconds


def _one_step_errors(a: Mapping[str, np.ndarray], keys: tuple[str, ...],
                     models: Mapping[str, learners.Learner]) -> dict[str, dict[str, float]]:
    """``one_step_error`` on every recorded sample of the selected trajectories, for models with a field."""
    flat = lambda v: v.reshape(-1, v.shape[-1])  # noqa: E731
    qk, pk, qdk, pdk = keys
    x = flat(np.concatenate([a[qk], a[pk]], axis=-1))
    xdot = flat(np.concatenate([a[qdk], a[pdk]], axis=-1))
    return {name: one_step_error(model, x, flat(a["ctrl"]), xdot) for name, model in models.items()
            if model.has_vector_field}


def _reference(horizons: Sequence[Horizon]) -> Horizon:
    return next((h for h in horizons if h.requested_s == REFERENCE_HORIZON_S), horizons[-1])


def _figure_data(record: Mapping, indices: np.ndarray, truth: Motion, sources: Mapping[str, Motion],
                 floors: Sequence[str], growth: Mapping, energy_quantiles: Mapping, horizons: Sequence[Horizon],
                 joints: Sequence[str], dt: float) -> dict[str, Any]:
    """The arrays the split's figures draw, from the first selected trajectory and the summaries."""
    traj = 0
    state = lambda m: {"q": m.q[traj], "p": m.p[traj], "kinetic": m.kinetic[traj],  # noqa: E731
                       "potential": m.potential[traj], "total": m.total[traj]}
    ref = _reference(horizons)
    boxes = {}
    for name, entry in [*record["models"].items(), *record["floors"].items()]:
        metrics = entry["horizons"][ref.label]
        boxes[name] = {stat: np.array([metrics[f"{stat}_joints"][j]["median"] for j in joints])
                       for stat in ("q_rmse", "q_mae", "p_rmse", "p_mae")}
    return {
        "time": np.arange(truth.q.shape[1]) * dt, "trajectory": int(indices[traj]),
        "joint": int(np.argmax(np.std(truth.q[traj], axis=0))),  # the joint that moves most in it
        "truth": state(truth), "predictions": {name: state(m) for name, m in sources.items()},
        "energy_error": {name: {"q25": q[0], "median": q[1], "q75": q[2]} for name, q in energy_quantiles.items()},
        "growth": growth, "boxes": boxes, "reference_horizon": ref, "floors": list(floors),
    }


def evaluate_split(ds: Dataset, split: str, indices: np.ndarray, keys: tuple[str, str, str, str],
                   models: Mapping[str, learners.Learner], horizons_s: Sequence[float], extra_horizons: Sequence[float],
                   joints: Sequence[str], mechanics: Mechanics) -> SplitResult:
    """Rolls every model and the MuJoCo floors out on one split's trajectories and computes every metric.

    Args:
        ds: the dataset; split: its split; indices: the selected trajectories.
        keys: the runs' dataset arrays of (q, p, q', p').
        models: {run folder name: learner}.
        horizons_s: requested horizons (s); extra_horizons: those the targets add.
        joints: coordinate names; mechanics: MuJoCo energy and power in the runs' coordinates.
    """
    dt = ds.dt
    qk, pk = keys[:2]
    a = ds.read(split, [*keys, "ctrl", "q", "qdot", "energy_kinetic", "energy_potential"], trajectories=indices)
    T = a[qk].shape[1]
    horizons = make_horizons(horizons_s, T, dt, extra=extra_horizons)
    steps = max(h.steps for h in horizons)  # shorter horizons are prefixes of the longest rollout
    window = slice(0, steps + 1)
    truth = mechanics.motion(a[qk][:, window], a[pk][:, window], a["ctrl"][:, window])
    recorded = a["energy_kinetic"][:, window] + a["energy_potential"][:, window]
    _, truth_dhdt = power_balance(truth.total, truth.power_in, truth.power_out, dt)
    sources, floors, seconds = _rollouts(ds, a, keys, models, steps, mechanics)

    record: dict[str, Any] = {
        "trajectories": len(indices), "indices": indices.tolist(),
        "excitation": dict(collections.Counter(ds.excitation(split)[i]["kind"] for i in indices)),
        "records": T, "duration_s": (T - 1) * dt, "horizons": [h.to_dict() for h in horizons],
        # MuJoCo's energy of the truth mapped through the same (q, p) -> (qpos, qvel) as the models,
        # against the energy recorded at the simulated state: checks the mapping.
        "energy_mapping_mismatch": float(np.max(relative_energy_error(truth.total, recorded))),
        "truth": {"horizons": {}}, "models": {}, "floors": {}, "seconds": seconds,
    }
    everything = {**sources, **floors}
    energy_err = {name: relative_energy_error(m.total, truth.total) for name, m in everything.items()}
    for h in horizons:
        power = power_summary(truth, truth_dhdt, h.steps, dt)
        record["truth"]["horizons"][h.label] = {} if power is None else {"power_residual": power}
    for name, motion in everything.items():
        entry = {"horizons": {h.label: horizon_metrics(motion, truth, energy_err[name], truth_dhdt, h, joints, dt)
                              for h in horizons}}
        (record["models"] if name in sources else record["floors"])[name] = entry
    for name, errors in _one_step_errors(a, keys, models).items():
        record["models"][name]["one_step"] = errors

    grid = _growth_indices(steps)
    growth = {name: {"q": quantile(prefix_rmse(m.q, truth.q), 0.5, axis=0),
                     "p": quantile(prefix_rmse(m.p, truth.p), 0.5, axis=0)} for name, m in everything.items()}
    energy_quantiles = {name: quantile(e, [0.25, 0.5, 0.75], axis=0) for name, e in energy_err.items()}
    record["growth"] = {"seconds": (grid * dt).tolist(),
                        "q_rmse": {k: v["q"][grid - 1].tolist() for k, v in growth.items()},
                        "p_rmse": {k: v["p"][grid - 1].tolist() for k, v in growth.items()}}
    record["energy_error_series"] = {"seconds": (grid * dt).tolist(),
                                     "median": {k: v[1][grid].tolist() for k, v in energy_quantiles.items()}}
    figure_data = _figure_data(record, indices, truth, sources, list(floors), growth, energy_quantiles, horizons,
                               joints, dt)
    return SplitResult(record=record, figure_data=figure_data)


# ----------------------------------------------------------------------------- identified parameters


def parameter_comparison(identified: Mapping[str, Sequence[float]], mj: mujoco.MjModel,
                         independent: Sequence[str], constraint_matrix: np.ndarray | None) -> dict[str, Any]:
    """Identified J, K, B (per joint) and k, b (per coupling) against the compiled MJCF.

    Args:
        identified: run.json ``identified`` (J, K, B per full joint in joint order; k, b per coupling).
        mj: the compiled model.
        independent: names of the independent joints (kept for the record; identifiability is read off A).
        constraint_matrix: (n_full, n) A of the run's coordinates, or ``None`` for full coordinates.

    Returns:
        ``parameters``: rows {parameter, element, unit, true, identified, error_pct, dependent};
        ``reduced``: relative Frobenius error (%) of A^T X A for X = M, K, D, the identifiable part.
    """
    joints = joint_parameters(mj)
    pairs_named = couplings(mj)
    names = [j.name for j in joints]
    true = {"J": [j.inertia for j in joints], "K": [j.stiffness for j in joints], "B": [j.damping for j in joints],
            "k": [c.stiffness for c in pairs_named], "b": [c.damping for c in pairs_named]}
    units = {"J": "kg m^2", "K": "N m/rad", "B": "N m s/rad", "k": "N m/rad", "b": "N m s/rad"}
    a = np.eye(len(names)) if constraint_matrix is None else np.asarray(constraint_matrix, dtype=float)

    def separable(joint: str) -> bool:
        # A joint's own J, K, B are identifiable only if it alone moves its independent coordinate:
        # q_dip = 0.7 q_pip makes pip's and dip's values enter A^T X A only in combination.
        nonzero = np.flatnonzero(a[names.index(joint)])
        return len(nonzero) == 1 and np.count_nonzero(a[:, nonzero[0]]) == 1

    def support(c) -> frozenset:
        d = a.T @ (np.eye(len(names))[names.index(c.joint_j)] - np.eye(len(names))[names.index(c.joint_i)])
        return frozenset(np.flatnonzero(np.abs(d) > 1e-12).tolist())

    supports = [support(c) for c in pairs_named]

    def coupling_separable(c) -> bool:
        # k_ij, b_ij are identifiable from the off-diagonal entry they alone fill: their reduced
        # direction must touch two coordinates, and no other coupling the same two.
        own = support(c)
        return len(own) == 2 and supports.count(own) == 1

    rows = []
    for key in ("J", "K", "B", "k", "b"):
        values = list(identified.get(key, []))
        if len(values) != len(true[key]):
            raise ValueError(f"identified {key} has {len(values)} values, the model has {len(true[key])}")
        elements = names if key in ("J", "K", "B") else [c.name for c in pairs_named]
        for element, t, v in zip(elements, true[key], values, strict=True):
            dependent = key in ("J", "K", "B") and not separable(element)
            if key in ("k", "b"):
                c = pairs_named[elements.index(element)]
                dependent = not coupling_separable(c)
            rows.append({"parameter": key, "element": element, "unit": units[key], "true": t, "identified": float(v),
                         "error_pct": percent_error(float(v), t), "dependent": dependent})
    pairs = [(names.index(c.joint_i), names.index(c.joint_j)) for c in pairs_named]
    incidence = incidence_matrix(tuple(pairs), len(names))  # the physical model's own K, D assembly
    reduced = {}
    for label, diag, weights in (("M", "J", None), ("K", "K", "k"), ("D", "B", "b")):
        mats = []
        for source in (true, identified):
            w = np.asarray(source[weights], dtype=float) if weights else np.zeros(len(pairs))
            matrix = coupled_matrix(torch.as_tensor(source[diag], dtype=torch.float64),
                                    torch.as_tensor(w, dtype=torch.float64), incidence).numpy()
            mats.append(a.T @ matrix @ a)
        reduced[label] = float(100 * np.linalg.norm(mats[1] - mats[0]) / np.linalg.norm(mats[0]))
    return {"parameters": rows, "reduced": reduced}


# ----------------------------------------------------------------------------- targets


def _median(split_record: Mapping, name: str, label: str) -> float | None:
    entry = split_record["models"].get(name)
    if entry is None or label not in entry["horizons"]:
        return None
    return entry["horizons"][label]["q_rmse"]["median"]


def _best(split_record: Mapping, names: Sequence[str], label: str) -> tuple[str, float | None] | None:
    scored = [(n, _median(split_record, n, label)) for n in names if n in split_record["models"]]
    if not scored:
        return None
    return min(scored, key=lambda kv: math.inf if kv[1] is None else kv[1])


def targets(results: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The project's targets as computed ratios of median q RMSE, each MET, MISSED or NOT EVALUATED.

    Best Hamiltonian model against the best plain model at 5 s on test and test_ood; for a
    paper-protocol folder also the best Hamiltonian model against nn at 10 s.
    """
    fam = results["models"]
    hamiltonian = [n for n, m in fam.items() if m["family"] == "hamiltonian"]
    plain = [n for n, m in fam.items() if m["family"] == "plain"]
    nn = [n for n, m in fam.items() if m["kind"] == "nn"]
    conservative = results.get("dataset", {}).get("model_name", "").endswith("_conservative")
    # A conservative variant is judged on energy conservation alone (and the paper's folder also on
    # its own target); the 0.5x accuracy target is the damped, actuated models'.
    wanted = [] if conservative else [("hamiltonian_vs_plain", s, REFERENCE_HORIZON_S, plain, "best plain",
                                       TARGET_RATIO) for s in ("test", "test_ood")]
    if results["protocol"]["paper"]:
        wanted += [("paper_hamiltonian_vs_nn", s, PAPER_HORIZON_S, nn, "nn", PAPER_TARGET_RATIO)
                   for s in ("test", "test_ood")]
    out = []
    for name, split, horizon_s, refs, ref_label, threshold in wanted:
        target = {"name": name, "split": split, "requested_horizon_s": horizon_s, "threshold": threshold,
                  "reference": ref_label}
        rec = results["splits"].get(split)
        label = horizon_label(horizon_s)
        horizon = None if rec is None else next((h for h in rec["horizons"] if h["label"] == label), None)
        best_h = None if rec is None else _best(rec, hamiltonian, label)
        best_r = None if rec is None else _best(rec, refs, label)
        if rec is None or horizon is None or best_h is None or best_r is None:
            why = ("split not evaluated" if rec is None else "horizon not evaluated" if horizon is None
                   else "no Hamiltonian run" if best_h is None else f"no {ref_label.removeprefix('best ')} run")
            out.append({**target, "status": "NOT EVALUATED", "reason": why})
            continue
        (h_name, h_value), (r_name, r_value) = best_h, best_r
        ratio = None
        if h_value is not None and r_value not in (None, 0):
            ratio = h_value / r_value
        elif h_value is not None and r_value is None:
            ratio = 0.0  # the reference diverged, the Hamiltonian model did not
        met = ratio is not None and ratio <= threshold
        out.append({**target, "horizon_s": horizon["seconds"], "clipped": horizon["clipped"],
                    "hamiltonian_model": h_name, "hamiltonian_q_rmse": h_value,
                    "reference_model": r_name, "reference_q_rmse": r_value, "ratio": ratio,
                    "status": "MET" if met else "MISSED"})
    if conservative:
        out += _energy_targets(results, [n for n, m in fam.items() if m["kind"] == "hnn"], plain)
    return out


def _energy_targets(results: Mapping[str, Any], hnns: Sequence[str], plain: Sequence[str]) -> list[dict[str, Any]]:
    """Conservative variants: the hnn's relative energy error at the longest horizon (about 100
    periods) at most ``CONSERVATIVE_ENERGY_TARGET``, with the plain models' drift beside it."""
    out = []
    for split, rec in results["splits"].items():
        horizon = max(rec["horizons"], key=lambda h: h["seconds"])
        target = {"name": "hnn_energy_conservation", "split": split, "horizon_s": horizon["seconds"],
                  "threshold": CONSERVATIVE_ENERGY_TARGET, "reference": "relative energy error"}

        def error(name: str, rec: Mapping = rec, horizon: Mapping = horizon) -> float | None:
            entry = rec["models"].get(name)
            return None if entry is None else entry["horizons"][horizon["label"]]["energy_error"]["median"]

        if not hnns:
            out.append({**target, "status": "NOT EVALUATED", "reason": "no hnn run"})
            continue
        best = min(hnns, key=lambda n: float("inf") if error(n) is None else error(n))
        value = error(best)
        out.append({**target, "hamiltonian_model": best, "energy_error": value,
                    "plain_energy_error": {n: error(n) for n in plain},
                    "status": "MET" if value is not None and value <= CONSERVATIVE_ENERGY_TARGET else "MISSED"})
    return out


# ----------------------------------------------------------------------------- report


def _g(x: Any) -> str:
    """A number for the report: 3 significant digits; ``None`` (non-finite in results.json) is ∞."""
    if x is None:
        return "∞"
    if isinstance(x, bool):
        return str(x)
    return f"{x:.3g}"


def _cell(entry: Mapping | None, *path: str) -> str:
    value: Any = entry
    for key in path:
        if not isinstance(value, Mapping) or key not in value:
            return "n/a"
        value = value[key]
    return _g(value)


def _horizon_text(h: Mapping) -> str:
    text = f"{h['seconds']:g} s"
    if h["clipped"]:
        text += f" (requested {h['requested_s']:g} s, clipped to the trajectories)"
    if h["for_targets"]:
        text += " (added for the targets)"
    return text


def _horizon_head(h: Mapping) -> str:
    """A column's horizon: the requested value, with the clipped one in brackets."""
    return f"{h['requested_s']:g} s" + (f" [{h['seconds']:g} s]" if h["clipped"] else "")


def _split_table(split: str, rec: Mapping, models: Mapping) -> list[str]:
    horizons = rec["horizons"]
    ref = next((h for h in horizons if h["requested_s"] == REFERENCE_HORIZON_S), horizons[-1])  # as _reference
    rl = ref["label"]
    rs = _horizon_head(ref)
    plain = [n for n, m in models.items() if m["family"] == "plain" and n in rec["models"]]
    best = _best(rec, plain, rl) if plain else None
    head = (["model"] + [f"q RMSE {_horizon_head(h)} (rad)" for h in horizons]
            + [f"IQR {rs} (rad)", f"q MAE {rs} (rad)", f"p RMSE {rs} (N m s)", f"energy error {rs}",
               f"power residual {rs}", "one-step q' / p'"])
    if best is not None:
        head.append(f"ratio vs {best[0]} {rs}")
    lines = [f"## {split}", ""]
    kinds = ", ".join(f"{k} {v}" for k, v in sorted(rec["excitation"].items()))
    lines += [f"{rec['trajectories']} trajectories ({kinds}) of {rec['duration_s']:g} s; "
              f"horizons {', '.join(_horizon_text(h) for h in horizons)}. Columns after the RMSEs are at {rs}.", ""]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    rows = [(n, e, False) for n, e in rec["models"].items()] + [(n, e, True) for n, e in rec["floors"].items()]
    for name, entry, is_floor in rows:
        at = entry["horizons"][rl]
        cells = [f"floor: {name}" if is_floor else name]
        cells += [_cell(entry, "horizons", h["label"], "q_rmse", "median") for h in horizons]
        cells += [_cell(at, "q_rmse", "iqr"), _cell(at, "q_mae", "median"), _cell(at, "p_rmse", "median"),
                  _cell(at, "energy_error", "median"), _cell(at, "power_residual", "median")]
        cells.append(f"{_cell(entry, 'one_step', 'qdot')} / {_cell(entry, 'one_step', 'pdot')}"
                     if "one_step" in entry else "n/a")
        if best is not None:
            value = at["q_rmse"]["median"]
            cells.append("n/a" if best[1] in (None, 0) else _g(None if value is None else value / best[1]))
        lines.append("| " + " | ".join(cells) + " |")
    truth = rec["truth"]["horizons"].get(rl, {})
    cells = ["MuJoCo (truth)"] + ["0"] * (len(horizons) + 4) + [_cell(truth, "power_residual", "median"), "n/a"]
    if best is not None:
        cells.append("0")
    lines += ["| " + " | ".join(cells) + " |", ""]
    diverged = [n for n, e, _ in rows if e["horizons"][rl]["q_rmse"]["diverged"]]
    if diverged:
        lines += ["Diverged rollouts at " + rs + ": " + ", ".join(
            f"{n} {rec['models'].get(n, rec['floors'].get(n))['horizons'][rl]['q_rmse']['diverged']}" for n in diverged)
            + " (counted as ∞).", ""]
    lines += [f"Energy of the truth through the (q, p) -> (qpos, qvel) map against the recorded energy: "
              f"max relative mismatch {_g(rec['energy_mapping_mismatch'])}.", ""]
    return lines


def _identified_table(identified: Mapping) -> list[str]:
    lines = ["## Identified parameters", "",
             "In reduced coordinates only A^T X A is identifiable: the joints an equality ties together (the "
             "follower and the joint it follows) enter it only in combination, so their own values, flagged "
             "*combined*, are not separately identifiable; the reduced-matrix errors are the test. J is compared "
             "with M_ii at qpos0.", ""]
    for name, entry in identified.items():
        lines += [f"**{name}**: error of A^T M A {_g(entry['reduced']['M'])} %, A^T K A {_g(entry['reduced']['K'])} %, "
                  f"A^T D A {_g(entry['reduced']['D'])} % (relative Frobenius).", "",
                  "| parameter | joint / coupling | MJCF | identified | error % | note |", "|---|---|---|---|---|---|"]
        for r in entry["parameters"]:
            err = "n/a" if "error_pct" not in r else _g(r["error_pct"]) if r["error_pct"] is not None else "n/a"
            lines.append(f"| {r['parameter']} ({r['unit']}) | {r['element']} | {r['true']:.4g} | {_g(r['identified'])} "
                         f"| {err} | {'combined' if r['dependent'] else ''} |")
        lines.append("")
    return lines


_TARGET_TITLES = {"hamiltonian_vs_plain": "Hamiltonian vs plain", "paper_hamiltonian_vs_nn": "paper: Hamiltonian vs nn"}


def _energy_target_text(t: Mapping) -> str:
    plain = ", ".join(f"{n} {_g(v)}" for n, v in t["plain_energy_error"].items())
    return (f"{t['hamiltonian_model']} relative energy error {_g(t['energy_error'])} after {t['horizon_s']:g} s "
            f"(target <= {t['threshold']:g}); plain models: {plain or 'none'}")


def _target_line(t: Mapping) -> str:
    if t["name"] == "hnn_energy_conservation":
        where = f"energy conservation, {t['split']}"
        if t["status"] == "NOT EVALUATED":
            return f"- **NOT EVALUATED** ({where}): {t['reason']}."
        return f"- **{t['status']}** ({where}): {_energy_target_text(t)}."
    where = f"{_TARGET_TITLES.get(t['name'], t['name'])}, {t['split']}, {t['requested_horizon_s']:g} s"
    if t["status"] == "NOT EVALUATED":
        return f"- **NOT EVALUATED** ({where}): {t['reason']}."
    clipped = f" (clipped to {t['horizon_s']:g} s)" if t["clipped"] else ""
    ref = t["reference_model"] if t["reference"] == t["reference_model"] else f"{t['reference']} {t['reference_model']}"
    return (f"- **{t['status']}** ({where}{clipped}): best Hamiltonian {t['hamiltonian_model']} "
            f"{_g(t['hamiltonian_q_rmse'])} rad vs {ref} {_g(t['reference_q_rmse'])} rad: "
            f"ratio {_g(t['ratio'])} (target <= {t['threshold']:g}).")


def results_markdown(results: Mapping[str, Any]) -> str:
    """The markdown report, generated from ``results.json``'s content alone.

    Args:
        results: the dict ``evaluate_runs`` returns (equal to ``json.loads`` of results.json).

    Returns:
        The text of results.md.
    """
    ds, proto = results["dataset"], results["protocol"]
    excitation = ", ".join(proto["excitation"]) if proto["excitation"] else "all kinds"
    splits = ", ".join(f"{s} ({r['trajectories']} trajectories)" for s, r in results["splits"].items())
    first = next(iter(results["splits"].values()))
    lines = [f"# Evaluation of {results['runs_dir']}", "",
             f"- dataset: `{ds['path']}` ({ds['model_name']}, sha256 `{ds['sha256'][:12]}`), coordinates "
             f"{', '.join(ds['coordinates'][:2])}, record interval {ds['dt']:g} s",
             f"- splits: {splits}; excitation: {excitation}"
             + (f"; at most {proto['max_trajectories']} per split" if proto["max_trajectories"] else ""),
             f"- horizons: {', '.join(_horizon_text(h) for h in first['horizons'])}",
             "- models: " + ", ".join(f"{n}{'' if n == m['variant'] else ' (' + m['variant'] + ')'} "
                                      f"(best epoch {m['best_epoch']})" for n, m in results["models"].items()),
             f"- protocol: {'paper (' + proto['paper_reason'] + ')' if proto['paper'] else 'project'}", "",
             "Errors are medians over trajectories of each trajectory's RMSE over the horizon; IQR is that "
             "RMSE's interquartile range. Energy error is |H(pred) - H(truth)| / |H(truth)| at the horizon's end, "
             "with H MuJoCo's total energy. Power residual is the RMS of dH/dt - q'^T tau_ext + q'^T B q' over the "
             "RMS of the truth's dH/dt; the truth's own row is what soft constraints and finite differences leave. "
             "One-step is the RMSE of q' and p' over their standard deviation. Floors are MuJoCo itself with another "
             "integrator or a 1e-6 perturbed initial state. ∞: a diverged rollout.", ""]
    for split, rec in results["splits"].items():
        lines += _split_table(split, rec, results["models"])
    if results.get("identified"):
        lines += _identified_table(results["identified"])
    lines += ["## Targets", ""] + [_target_line(t) for t in results["targets"]] + [""]
    if results["notes"]:
        lines += ["## Notes", ""] + [f"- {n}" for n in results["notes"]] + [""]
    lines += ["## Figures", ""] + [f"- [{Path(f).stem}]({f})" for f in results["figures"]] + [""]
    return "\n".join(lines)


# ----------------------------------------------------------------------------- entry point


def _json_ready(value: Any) -> Any:
    """Plain JSON: numpy scalars and arrays to Python, non-finite floats to None."""
    if isinstance(value, Mapping):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple | np.ndarray):
        return [_json_ready(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _model_record(run: Run) -> dict[str, Any]:
    rec = run.record
    return {"kind": run.kind, "physical": run.physical, "variant": run.variant, "family": run.family,
            "best_epoch": rec["best"]["epoch"], "best_val_rollout_rmse": rec["best"].get("val_rollout_rmse"),
            "stopped": rec["stopped"], "epochs": len(rec["history"]), "train_seconds": rec["seconds"],
            "paper_table": bool(rec["train_config"].get("paper_table"))}


def _paper_protocol(runs_dir: Path, runs: Sequence[Run]) -> tuple[bool, str]:
    if "paper" in runs_dir.name.lower():
        return True, f"folder name {runs_dir.name!r}"
    if all(r.record["train_config"].get("paper_table") for r in runs):
        return True, "every run trained on the paper table"
    return False, ""


def _one_joint(state: Mapping[str, np.ndarray], j: int) -> dict[str, np.ndarray]:
    return {"q": state["q"][:, j], "p": state["p"][:, j], "energy": state["total"]}


def _write_figures(out_dir: Path, runs: Sequence[Run], split_results: Mapping[str, SplitResult],
                   identified: Mapping[str, Any], joints: Sequence[str]) -> list[str]:
    out_dir.mkdir(parents=True, exist_ok=True)
    written = [figures.loss_curves({r.name: r.record["history"] for r in runs}, out_dir / "loss_curves.png")]
    for split, res in split_results.items():
        d = res.figure_data
        j = d["joint"]
        tag = f"{split}, trajectory {d['trajectory']}"
        preds = d["predictions"]
        ref = d["reference_horizon"]
        written += [
            figures.trajectories(d["time"], d["truth"], preds, joints, out_dir / f"{split}_trajectory.png", title=tag),
            figures.phase_portraits(_one_joint(d["truth"], j), {n: _one_joint(s, j) for n, s in preds.items()},
                                    joints[j], out_dir / f"{split}_phase_portrait.png", title=tag),
            figures.phase_comparison(_one_joint(d["truth"], j), {n: _one_joint(s, j) for n, s in preds.items()},
                                     joints[j], out_dir / f"{split}_phase_comparison.png", title=tag),
            figures.energies(d["time"], d["truth"], preds, out_dir / f"{split}_energy.png", title=tag),
            figures.error_boxes(d["boxes"], joints, out_dir / f"{split}_error_boxes.png",
                                title=f"{split}, {ref.seconds:g} s horizon", floors=d["floors"]),
            figures.error_growth(d["time"][1:], d["growth"], out_dir / f"{split}_error_growth.png", title=split,
                                 floors=d["floors"]),
            figures.energy_error(d["time"], d["energy_error"], out_dir / f"{split}_energy_error.png", title=split,
                                 floors=d["floors"]),
        ]
    if identified:
        written.append(figures.identified_parameters({n: e["parameters"] for n, e in identified.items()},
                                                     out_dir / "identified_parameters.png"))
    return [f"{FIGURES_DIR}/{Path(p).name}" for p in written]


def evaluate_runs(runs_dir: Path, *, models: list[str] | None = None, horizons_s: Sequence[float] = (1.0, 5.0, 20.0),
                  splits: Sequence[str] = ("test", "test_ood"), excitation: tuple[str, ...] | None = None,
                  max_trajectories: int | None = None, device: str = "cpu") -> dict:
    """Evaluates every run of a runs folder on held-out trajectories and writes the report.

    Every model is rolled out from each selected trajectory's initial state under its recorded
    controls, once over the longest horizon (shorter horizons are prefixes of it), next to MuJoCo
    floors (another integrator; a 1e-6 perturbed initial state) from the same states.

    Args:
        runs_dir: folder whose subfolders are run folders (``checkpoint.pt`` and ``run.json``).
        models: only these run folders (by name); default all.
        horizons_s: prediction horizons (s); longer than the trajectories means clipped to them.
            5 s (and 10 s for a paper-protocol folder) are added when missing: the targets use them.
        splits: dataset splits to evaluate, each separately.
        excitation: only trajectories of these excitation kinds (paper protocol: free, free_velocity).
        max_trajectories: at most this many trajectories per split (the first ones selected).
        device: torch device of the learners.

    Returns:
        The content of ``runs_dir/results.json`` (also written, with ``results.md`` and
        ``runs_dir/figures/*.png``): schema_version, runs_dir, created_utc, seconds, dataset,
        protocol, models, splits, identified, targets, notes, figures.

    Raises:
        ValueError: bad arguments, no runs, unknown model folders, runs of different datasets, or
            a dataset that cannot be found or has changed (one-line messages).
    """
    t_start = time.perf_counter()
    runs_dir = Path(runs_dir)
    horizons_s = tuple(horizons_s)
    _check_arguments(horizons_s, tuple(splits), excitation, max_trajectories)
    runs = discover_runs(runs_dir, models)
    data_path, provenance = common_dataset(runs, runs_dir)
    with Dataset(data_path) as ds:
        results = _evaluate(runs_dir, runs, ds, provenance, horizons_s, tuple(splits), excitation, max_trajectories,
                            device)
    results["seconds"] = time.perf_counter() - t_start
    text = json.dumps(_json_ready(results), indent=1, allow_nan=False)
    clean = json.loads(text)  # results.md comes from exactly what results.json holds
    atomic_write_text(runs_dir / RESULTS_JSON, text + "\n")
    atomic_write_text(runs_dir / RESULTS_MD, results_markdown(clean))
    return clean


def _load_models(runs: Sequence[Run], ds: Dataset, keys: tuple[str, ...], device: str) -> dict[str, learners.Learner]:
    out = {}
    for run in runs:
        model, payload = load_learner(run.path, device=device)
        check_compatible(payload, ds, keys)
        out[run.name] = model.eval()
    return out


def _identified(runs: Sequence[Run], ds: Dataset, mj: mujoco.MjModel, reduced: bool) -> dict[str, Any]:
    constraint = ds.root("constraint_matrix") if reduced else None
    return {run.name: parameter_comparison(run.record["identified"], mj, list(ds.attrs["independent_joints"]),
                                           constraint)
            for run in runs if run.physical and "identified" in run.record}


def _dataset_record(ds: Dataset, provenance: Mapping, keys: Sequence[str], joints: Sequence[str]) -> dict[str, Any]:
    return {"path": str(ds.path), "sha256": provenance["sha256"], "model_name": provenance["model_name"],
            "coordinates": list(keys), "dt": ds.dt, "record_every": int(ds.attrs["record_every"]),
            "integrator": ds.attrs["integrator"], "joints": list(joints), "all_joints": list(ds.attrs["joint_names"]),
            "independent_joints": list(ds.attrs["independent_joints"])}


def _evaluate(runs_dir: Path, runs: Sequence[Run], ds: Dataset, provenance: Mapping, horizons_s: Sequence[float],
              splits: Sequence[str], excitation: Sequence[str] | None, max_trajectories: int | None,
              device: str) -> dict[str, Any]:
    """``evaluate_runs`` once its runs and dataset are found: the results, with the figures written."""
    missing = [s for s in splits if s not in ds.splits]
    if missing:
        raise ValueError(f"dataset {ds.path} has no split(s) {missing}: it has {list(ds.splits)}")
    mj = with_integrator(ds.model_xml)
    if int(ds.attrs["record_every"]) != round(ds.dt / mj.opt.timestep):
        raise ValueError(f"dataset {ds.path}: record_every {ds.attrs['record_every']} does not match dt / timestep")
    selected = {split: select_trajectories([e["kind"] for e in ds.excitation(split)], excitation, max_trajectories,
                                           split) for split in splits}  # every selection checked before any work
    keys = tuple(provenance["coordinates"])
    reduced = keys[0] == "q_ind"
    joints = list(ds.attrs["independent_joints"] if reduced else ds.attrs["joint_names"])
    learned = _load_models(runs, ds, keys, device)
    paper, paper_reason = _paper_protocol(runs_dir, runs)
    extra = [REFERENCE_HORIZON_S] + ([PAPER_HORIZON_S] if paper else [])
    mechanics = Mechanics(mj, reduced)
    split_results = {split: evaluate_split(ds, split, indices, keys, learned, horizons_s, extra, joints, mechanics)
                     for split, indices in selected.items()}
    identified = _identified(runs, ds, mj, reduced)
    results: dict[str, Any] = {
        "schema_version": SCHEMA_VERSION,
        "runs_dir": str(runs_dir),
        "created_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "dataset": _dataset_record(ds, provenance, keys, joints),
        "protocol": {"paper": paper, "paper_reason": paper_reason, "splits": list(splits),
                     "excitation": list(excitation) if excitation else None, "max_trajectories": max_trajectories,
                     "horizons_requested_s": list(horizons_s), "reference_horizon_s": REFERENCE_HORIZON_S,
                     "target_ratio": TARGET_RATIO, "paper_target_ratio": PAPER_TARGET_RATIO,
                     "perturbation": PERTURBATION, "energy_floor": ENERGY_FLOOR},
        "models": {r.name: _model_record(r) for r in runs},
        "splits": {s: r.record for s, r in split_results.items()},
        "identified": identified,
        "notes": _notes(split_results, paper, excitation, reduced, identified),
    }
    results["targets"] = targets(results)
    results["figures"] = _write_figures(runs_dir / FIGURES_DIR, runs, split_results, identified, joints)
    return results


def _notes(split_results: Mapping[str, SplitResult], paper: bool, excitation: Sequence[str] | None, reduced: bool,
           identified: Mapping) -> list[str]:
    notes = []
    for split, res in split_results.items():
        for h in res.record["horizons"]:
            if h["clipped"]:
                notes.append(f"{split}: the {h['requested_s']:g} s horizon is clipped to the trajectories' "
                             f"{h['seconds']:g} s.")
    if paper and excitation is None:
        notes.append("paper protocol without an excitation filter: the paper evaluates free responses "
                     "(--excitation free,free_velocity).")
    if reduced:
        notes.append("errors are in the independent coordinates (q_ind, p_ind) the runs learned; energies map them "
                     "to the full joints through the joint equalities.")
    if identified and reduced:
        notes.append("identified parameters of dependent joints are reported but not separately identifiable in "
                     "reduced coordinates (only A^T X A is).")
    notes.append(f"relative energy error divides by max(|H|, {ENERGY_FLOOR:g} x the trajectory's peak |H|).")
    return notes


def readme_summary(results: Mapping[str, Any]) -> str:
    """A short markdown block for the README: median q RMSE per model and split, and the targets.

    Generated from ``results.json`` alone, like ``results_markdown``.
    """
    name = Path(results["runs_dir"]).name
    lines = [f"**{name}** ({results['dataset']['model_name']}; `python -m pipeline evaluate --runs "
             f"{results['runs_dir']}`; full report in `{results['runs_dir']}/{RESULTS_MD}`)", ""]
    columns = [(split, h) for split, rec in results["splits"].items() for h in rec["horizons"]
               if h["requested_s"] in (1.0, REFERENCE_HORIZON_S, PAPER_HORIZON_S)]
    lines += ["| model | " + " | ".join(f"{s} {_horizon_head(h)}" for s, h in columns) + " |",
              "|---|" + "---|" * len(columns)]
    for model in results["models"]:
        cells = [_cell(results["splits"][s]["models"].get(model), "horizons", h["label"], "q_rmse", "median")
                 for s, h in columns]
        lines.append(f"| {model} | " + " | ".join(cells) + " |")
    for floor in next(iter(results["splits"].values()))["floors"]:
        cells = [_cell(results["splits"][s]["floors"].get(floor), "horizons", h["label"], "q_rmse", "median")
                 for s, h in columns]
        lines.append(f"| floor: {floor} | " + " | ".join(cells) + " |")
    lines += ["", "Median over trajectories of the q RMSE (rad) over each horizon.", ""]
    for t in results["targets"]:
        if t["status"] == "NOT EVALUATED":
            lines.append(f"- {t['name']} ({t['split']}): NOT EVALUATED ({t['reason']})")
            continue
        if t["name"] == "hnn_energy_conservation":
            lines.append(f"- {t['name']} ({t['split']}): **{t['status']}**, {_energy_target_text(t)}")
            continue
        lines.append(f"- {t['name']} ({t['split']}, {t['horizon_s']:g} s): **{t['status']}**, "
                     f"{t['hamiltonian_model']} / {t['reference_model']} = {_g(t['ratio'])} "
                     f"(target <= {t['threshold']:g})")
    if results.get("identified"):
        for run, ident in results["identified"].items():
            worst = max((abs(r["error_pct"]) for r in ident["parameters"]
                         if r.get("error_pct") is not None and not r.get("dependent")), default=None)
            red = ident["reduced"]
            lines.append(f"- {run}: identified A^T M A, A^T K A, A^T D A within {_g(red['M'])} %, {_g(red['K'])} %, "
                         f"{_g(red['D'])} %; largest error of a separately identifiable parameter {_g(worst)} %")
    return "\n".join(lines) + "\n"
