"""A start estimated by the model itself: the state at a prefix's first record that makes the model's own rollout
best fit the observed angles over the prefix (Levenberg-Marquardt on the output error), then carried by that
rollout to the prefix's last record, where the judged rollout starts.

The smoother (``sensors.estimate_state``) reads the angles of a few records; a model's rollout reads the whole
prefix through its own dynamics, which averages the encoders' noise out of q' far better where the model is good.
Each trajectory is its own small problem (2n unknowns), solved for the whole batch at once: every iteration is
one batched rollout of each trajectory and of its 2n perturbed copies (forward differences).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

PREFIX_S = 0.5  # s of observed angles before the judged start, the same for every model and the floor
SMOOTHER = "smoother"  # the estimators by name, as results.json records them
PREFIX_FIT = "prefix_fit"
ITERATIONS = 10  # Levenberg-Marquardt iterations: 2n unknowns converge in a few
EPS = 1e-6  # forward differences' step on (q, q'), in float64


def prefix_records(dt: float) -> int:
    """The prefix's records after its first (the judged start's index)."""
    return max(2, round(PREFIX_S / dt))


def fit_start(roll: Callable[[np.ndarray, np.ndarray], np.ndarray], target: np.ndarray, q0: np.ndarray,
              v0: np.ndarray, *, iterations: int = ITERATIONS, eps: float = EPS) -> tuple[np.ndarray, np.ndarray]:
    """(N, n) q and q' at a prefix's first record whose rollout best fits (N, T, n) observed angles.

    Args:
        roll: (M, n) q, (M, n) q' -> (M, T, n) the model's q over the prefix from those states (record 0 first);
            its rows are independent (each copy of each trajectory is rolled out with that trajectory's controls:
            row ``j`` of a call with ``k N`` rows is trajectory ``j % N``).
        target: the observed angles over the prefix.
        q0, v0: the initial guess (the smoother's).
        iterations: at most this many; a trajectory whose step does not lower its cost raises its damping.
        eps: the forward differences' step.
    """
    n_traj, n = q0.shape
    x = np.concatenate([q0, v0], axis=-1).astype(float)
    k = 2 * n
    damping = np.full(n_traj, 1e-3)

    def residual(states: np.ndarray) -> np.ndarray:
        copies = len(states) // n_traj
        q = roll(states[:, :n], states[:, n:])
        return (q - np.tile(target, (copies, 1, 1))).reshape(len(states), -1)

    r = residual(x)
    cost = np.where(np.isfinite(r).all(-1), np.sum(r**2, -1), np.inf)
    for _ in range(iterations):
        perturbed = np.concatenate([x + eps * np.eye(k)[j] for j in range(k)])  # copy j of every trajectory
        jac = (residual(perturbed).reshape(k, n_traj, -1) - r) / eps  # (k, N, T n)
        jac = np.where(np.isfinite(jac), jac, 0.0).transpose(1, 2, 0)  # (N, T n, k)
        jtj = jac.transpose(0, 2, 1) @ jac
        grad = np.einsum("nrk,nr->nk", jac, np.where(np.isfinite(r), r, 0.0))
        scale = np.maximum(np.einsum("nkk->nk", jtj), 1e-12)
        step = -np.linalg.solve(jtj + damping[:, None, None] * np.eye(k) * scale[:, :, None], grad[..., None])[..., 0]
        trial = x + step
        r_trial = residual(trial)
        cost_trial = np.where(np.isfinite(r_trial).all(-1), np.sum(r_trial**2, -1), np.inf)
        better = cost_trial < cost
        x[better], r[better], cost[better] = trial[better], r_trial[better], cost_trial[better]
        damping = np.where(better, damping / 3, damping * 10)
    return x[:, :n], x[:, n:]


def fit_mujoco_start(mj, roll: Callable[[np.ndarray, np.ndarray], np.ndarray], target: np.ndarray,
                     qpos: np.ndarray, qvel: np.ndarray, *,
                     iterations: int = ITERATIONS) -> tuple[np.ndarray, np.ndarray]:
    """``fit_start`` for a MuJoCo model in every joint's coordinates: the independent joints' (q, q') are fitted
    and the joint equalities set the rest.

    Args:
        mj: the model (its joint equalities).
        roll: (M, nq) qpos, (M, nv) qvel -> (M, T, nq) the model's qpos over the prefix (rows as in ``fit_start``).
        target: (N, T, nq) every joint's observed angles over the prefix.
        qpos, qvel: (N, nq), (N, nv) the first guess.
        iterations: Levenberg-Marquardt's, at most.
    """
    from pipeline.sim import constraints

    red = constraints.reduction(mj)
    iq, iv = mj.jnt_qposadr[red.independent], mj.jnt_dofadr[red.independent]
    n_traj = len(qpos)

    def full(q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        copies = len(q) // n_traj
        fq, fv = np.tile(qpos, (copies, 1)), np.tile(qvel, (copies, 1))
        fq[:, iq], fv[:, iv] = q, v
        return constraints.project(mj, red, fq, fv)

    q, v = fit_start(lambda q, v: roll(*full(q, v))[..., iq], target[..., iq], qpos[:, iq], qvel[:, iv],
                     iterations=iterations)
    return full(q, v)
