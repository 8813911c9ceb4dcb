"""Joint equalities (``polycoef``) as a map from independent to all joint coordinates.

A joint equality q_1 = c0 + c1 q_2 + c2 q_2^2 + c3 q_2^3 + c4 q_2^4 makes q_1 a function of q_2.
The joints no active equality determines are the independent coordinates; on the constraint
manifold q_all = phi(q_ind), q'_all = J(q_ind) q'_ind with J = d phi / d q_ind. The dynamics is
Hamiltonian there, with the reduced momentum p_ind = J^T M(q) J q'_ind.

Only hinge and slide joints take part (``models.movable_joints``; their qpos and dof indices
coincide with joint order when the model has no ball or free joints, and both are tracked
separately here regardless). This module is the one implementation of the polynomial equality.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from pipeline.sim.models import movable_joints


@dataclasses.dataclass(frozen=True, eq=False)
class Reduction:
    """How dependent joints follow independent ones.

    Attributes:
        independent: joint ids not determined by any active joint equality, in joint order.
        dependent: (joint1 id, joint2 id or -1, polycoef (5,)) for each active joint equality.
    """

    independent: np.ndarray
    dependent: tuple[tuple[int, int, np.ndarray], ...]

    @property
    def is_trivial(self) -> bool:
        return not self.dependent


def reduction(mj: mujoco.MjModel) -> Reduction:
    """Reads the active joint equalities of a model.

    Raises:
        ValueError: an equality whose driving joint is itself dependent (chains are not supported),
            or a joint determined twice.
    """
    dependent = []
    for e in range(mj.neq):
        if int(mj.eq_type[e]) != int(mujoco.mjtEq.mjEQ_JOINT) or not mj.eq_active0[e]:
            continue
        dependent.append((int(mj.eq_obj1id[e]), int(mj.eq_obj2id[e]), mj.eq_data[e, :5].copy()))
    followers = [d[0] for d in dependent]
    if len(set(followers)) != len(followers):
        raise ValueError("a joint is determined by more than one joint equality")
    for _, leader, _ in dependent:
        if leader in followers:
            raise ValueError("chained joint equalities (a driving joint that is itself driven) are not supported")
    independent = np.array([j for j in movable_joints(mj) if j not in followers], dtype=int)
    return Reduction(independent=independent, dependent=tuple(dependent))


def _poly(c: np.ndarray, x: float | np.ndarray) -> tuple[float, float, float]:
    """Value, first and second derivative of c0 + c1 x + ... + c4 x^4."""
    value = c[0] + x * (c[1] + x * (c[2] + x * (c[3] + x * c[4])))
    d1 = c[1] + x * (2 * c[2] + x * (3 * c[3] + x * 4 * c[4]))
    d2 = 2 * c[2] + x * (6 * c[3] + x * 12 * c[4])
    return value, d1, d2


def project(mj: mujoco.MjModel, red: Reduction, qpos: np.ndarray, qvel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sets every dependent joint from its driver so that (qpos, qvel) lies on the manifold.

    Args:
        qpos: (..., nq); qvel: (..., nv), any leading shape. Neither is changed.

    Returns:
        Copies with each follower's position c(q_driver) and velocity c'(q_driver) q'_driver.
    """
    qpos, qvel = np.array(qpos, dtype=float), np.array(qvel, dtype=float)
    for follower, leader, c in red.dependent:
        x = qpos[..., mj.jnt_qposadr[leader]] if leader >= 0 else np.zeros(qpos.shape[:-1])
        xd = qvel[..., mj.jnt_dofadr[leader]] if leader >= 0 else np.zeros(qvel.shape[:-1])
        value, d1, _ = _poly(c, x)
        qpos[..., mj.jnt_qposadr[follower]] = value
        qvel[..., mj.jnt_dofadr[follower]] = d1 * xd
    return qpos, qvel


def embed(mj: mujoco.MjModel, red: Reduction, q_ind: np.ndarray) -> np.ndarray:
    """Joint positions (..., nq) on the manifold from independent coordinates (..., n_ind); others at qpos0."""
    q_ind = np.asarray(q_ind, dtype=float)
    qpos = np.broadcast_to(mj.qpos0, (*q_ind.shape[:-1], mj.nq)).copy()
    qpos[..., mj.jnt_qposadr[red.independent]] = q_ind
    qpos, _ = project(mj, red, qpos, np.zeros((*q_ind.shape[:-1], mj.nv)))
    return qpos


def jacobian(mj: mujoco.MjModel, red: Reduction, qpos: np.ndarray, qvel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """J = d q_all / d q_ind and its time derivative along qvel, batched.

    Args:
        qpos: (..., nq); qvel: (..., nv).

    Returns:
        J and dJ/dt, each (..., nv, n_ind). Rows of dofs outside hinge/slide joints are zero.
    """
    batch = qpos.shape[:-1]
    n_ind = len(red.independent)
    jac = np.zeros((*batch, mj.nv, n_ind))
    jac_dot = np.zeros((*batch, mj.nv, n_ind))
    column = {int(j): k for k, j in enumerate(red.independent)}
    for j, k in column.items():
        jac[..., mj.jnt_dofadr[j], k] = 1.0
    for follower, leader, c in red.dependent:
        if leader < 0:
            continue
        x = qpos[..., mj.jnt_qposadr[leader]]
        xd = qvel[..., mj.jnt_dofadr[leader]]
        _, d1, d2 = _poly(c, x)
        k = column[leader]
        jac[..., mj.jnt_dofadr[follower], k] = d1
        jac_dot[..., mj.jnt_dofadr[follower], k] = d2 * xd
    return jac, jac_dot


def linear_matrix(mj: mujoco.MjModel, red: Reduction) -> np.ndarray | None:
    """The constant J when every equality is affine in its driver (polycoef c2..c4 zero), else None."""
    if any(np.any(c[2:] != 0) for _, _, c in red.dependent):
        return None
    jac, _ = jacobian(mj, red, mj.qpos0, np.zeros(mj.nv))
    return jac
