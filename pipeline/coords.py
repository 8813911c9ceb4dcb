"""Learned states (q, p), in independent or full coordinates, back to MuJoCo's qpos and qvel."""

from __future__ import annotations

import mujoco
import numpy as np


def to_mujoco(
    mj: mujoco.MjModel, q: np.ndarray, p: np.ndarray, constraint: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """Full joint positions and velocities of states a learner predicts.

    On the equality manifold qpos = A q and qvel = A q'_ind, with the reduced momentum
    p = A^T M(qpos) A q'_ind, so q'_ind = (A^T M A)^-1 p. Without a constraint, qvel = M(q)^-1 p.

    Args:
        mj: the compiled model (hinge and slide joints: nq == nv).
        q: (T, n) coordinates (rad).
        p: (T, n) momenta (N m s).
        constraint: A (nv, n), or None for full coordinates.

    Returns:
        qpos (T, nq) and qvel (T, nv); rows where q or p are not finite stay NaN.
    """
    if mj.nq != mj.nv:
        raise ValueError(f"expected hinge/slide joints only (nq == nv), got nq={mj.nq}, nv={mj.nv}")
    a = np.eye(mj.nv) if constraint is None else np.asarray(constraint)
    if q.shape != p.shape or q.ndim != 2 or q.shape[1] != a.shape[1]:
        raise ValueError(f"expected q and p of shape (T, {a.shape[1]}), got {q.shape} and {p.shape}")
    data = mujoco.MjData(mj)
    qpos = q @ a.T
    qvel = np.full((len(q), mj.nv), np.nan)
    mass = np.zeros((mj.nv, mj.nv))
    for t in range(len(q)):
        if not (np.all(np.isfinite(qpos[t])) and np.all(np.isfinite(p[t]))):
            continue
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(mj, data)
        mujoco.mj_comPos(mj, data)
        mujoco.mj_crb(mj, data)
        mujoco.mj_fullM(mj, data, mass)
        qvel[t] = a @ np.linalg.solve(a.T @ mass @ a, p[t])
    return qpos, qvel
