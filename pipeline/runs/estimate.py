"""A start estimated by the model itself: the state at a prefix's first record that makes the model's own rollout
best fit the observed angles over the prefix (Levenberg-Marquardt on the output error), then carried by that
rollout to the prefix's last record, where the judged rollout starts.

The smoother (``sensors.estimate_state``) reads the angles of a few records; a model's rollout reads the whole
prefix through its own dynamics, which averages the encoders' noise out of q' far better where the model is good.
Each trajectory is its own small problem (2n unknowns), solved for the whole batch at once: every iteration is
one batched rollout of each trajectory still moving and of its 2n perturbed copies (forward differences); a
trajectory whose fit has settled drops out of the batch.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

PREFIX_S = 0.5  # s of observed angles before the judged start, the same for every model and the floor
SMOOTHER = "smoother"  # the estimators by name, as results.json records them
PREFIX_FIT = "prefix_fit"
ITERATIONS = 10  # Levenberg-Marquardt iterations: 2n unknowns converge in a few
EPS = 1e-6  # forward differences' step on (q, q'), in float64
# A trajectory's fit stops once a step gains this little of its cost or moves its state this little: further
# iterations would move the state far less than any encoder's noise (tests/runs/test_estimate.py holds the
# settled fit to the full budget's).
FTOL = 1e-10
XTOL = 1e-10


def prefix_records(dt: float) -> int:
    """The prefix's records after its first (the judged start's index)."""
    return max(2, round(PREFIX_S / dt))


def fit_start(roll: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray], target: np.ndarray, q0: np.ndarray,
              v0: np.ndarray, *, iterations: int = ITERATIONS, eps: float = EPS, ftol: float = FTOL,
              xtol: float = XTOL) -> tuple[np.ndarray, np.ndarray]:
    """(N, n) q and q' at a prefix's first record whose rollout best fits (N, T, n) observed angles.

    Args:
        roll: (M, n) q, (M, n) q', (M,) rows -> (M, T, n) the model's q over the prefix from those states (record
            0 first); row ``i`` is trajectory ``rows[i]``'s, rolled out under that trajectory's controls, and rows
            are independent of each other.
        target: the observed angles over the prefix.
        q0, v0: the initial guess (the smoother's).
        iterations: at most this many; a trajectory whose step does not lower its cost raises its damping.
        eps: the forward differences' step.
        ftol, xtol: a trajectory is done, and rolled out no more, once a step lowers its cost by less than
            ``ftol`` of it or moves its state by less than ``xtol`` of its size (MINPACK's tests).
    """
    n_traj, n = q0.shape
    x = np.concatenate([q0, v0], axis=-1).astype(float)
    k = 2 * n
    damping = np.full(n_traj, 1e-3)
    flat_target = target.reshape(n_traj, -1)

    def residual(states: np.ndarray, rows: np.ndarray) -> np.ndarray:
        return roll(states[:, :n], states[:, n:], rows).reshape(len(states), -1) - flat_target[rows]

    def cost_of(r: np.ndarray) -> np.ndarray:
        return np.where(np.isfinite(r).all(-1), np.sum(r**2, -1), np.inf)

    r = residual(x, np.arange(n_traj))
    cost = cost_of(r)
    active = np.ones(n_traj, dtype=bool)
    for _ in range(iterations):
        rows = np.flatnonzero(active)
        if not len(rows):
            break
        xa, ra, m = x[rows], r[rows], len(rows)
        perturbed = (xa[None] + eps * np.eye(k)[:, None, :]).reshape(k * m, k)  # copy j of every trajectory
        jac = (residual(perturbed, np.tile(rows, k)).reshape(k, m, -1) - ra) / eps  # (k, m, T n)
        jac = np.where(np.isfinite(jac), jac, 0.0).transpose(1, 2, 0)  # (m, T n, k)
        jtj = jac.transpose(0, 2, 1) @ jac
        grad = np.einsum("nrk,nr->nk", jac, np.where(np.isfinite(ra), ra, 0.0))
        scale = np.maximum(np.einsum("nkk->nk", jtj), 1e-12)
        step = -np.linalg.solve(jtj + damping[rows, None, None] * np.eye(k) * scale[:, :, None],
                                grad[..., None])[..., 0]
        trial = xa + step
        r_trial = residual(trial, rows)
        cost_trial = cost_of(r_trial)
        before = cost[rows]
        better = cost_trial < before
        settled = np.isfinite(before) & better & (before - cost_trial <= ftol * before)
        still = np.linalg.norm(step, axis=-1) <= xtol * (xtol + np.linalg.norm(xa, axis=-1))
        won = rows[better]
        x[won], r[won], cost[won] = trial[better], r_trial[better], cost_trial[better]
        damping[rows] = np.where(better, damping[rows] / 3, damping[rows] * 10)
        active[rows[settled | still]] = False
    return x[:, :n], x[:, n:]


def fit_mujoco_start(mj, roll: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray], target: np.ndarray,
                     qpos: np.ndarray, qvel: np.ndarray, *,
                     iterations: int = ITERATIONS) -> tuple[np.ndarray, np.ndarray]:
    """``fit_start`` for a MuJoCo model in every joint's coordinates: the independent joints' (q, q') are fitted
    and the joint equalities set the rest.

    Args:
        mj: the model (its joint equalities).
        roll: (M, nq) qpos, (M, nv) qvel, (M,) rows -> (M, T, nq) the model's qpos over the prefix (rows as in
            ``fit_start``).
        target: (N, T, nq) every joint's observed angles over the prefix.
        qpos, qvel: (N, nq), (N, nv) the first guess.
        iterations: Levenberg-Marquardt's, at most.
    """
    from pipeline.sim import constraints

    red = constraints.reduction(mj)
    iq, iv = mj.jnt_qposadr[red.independent], mj.jnt_dofadr[red.independent]

    def full(q: np.ndarray, v: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        fq, fv = qpos[rows], qvel[rows]
        fq[:, iq], fv[:, iv] = q, v
        return constraints.project(mj, red, fq, fv)

    q, v = fit_start(lambda q, v, rows: roll(*full(q, v, rows), rows)[..., iq], target[..., iq], qpos[:, iq],
                     qvel[:, iv], iterations=iterations)
    return full(q, v, np.arange(len(qpos)))
