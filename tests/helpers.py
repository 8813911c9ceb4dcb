"""Small test utilities shared across test files."""

from __future__ import annotations

import mujoco
import numpy as np


def random_ctrl(mj: mujoco.MjModel, rng: np.random.Generator) -> np.ndarray:
    """Uniform controls within each actuator's ctrlrange."""
    lo, hi = mj.actuator_ctrlrange[:, 0], mj.actuator_ctrlrange[:, 1]
    return lo + (hi - lo) * rng.random(mj.nu)


def random_qpos(mj: mujoco.MjModel, rng: np.random.Generator, fraction: float = 0.8) -> np.ndarray:
    """Joint angles uniformly within ``fraction`` of each limited joint's range (+-1 rad if unlimited)."""
    q = np.zeros(mj.nq)
    for j in range(mj.njnt):
        lo, hi = mj.jnt_range[j] if mj.jnt_limited[j] else (-1.0, 1.0)
        mid, half = (lo + hi) / 2, (hi - lo) / 2 * fraction
        q[mj.jnt_qposadr[j]] = rng.uniform(mid - half, mid + half)
    return q


def satisfy_equalities(mj: mujoco.MjModel, q: np.ndarray) -> np.ndarray:
    """Projects joint angles onto the joint-equality manifold (q1 = poly(q2))."""
    q = q.copy()
    for e in range(mj.neq):
        if mj.eq_type[e] != mujoco.mjtEq.mjEQ_JOINT:
            continue
        c = mj.eq_data[e, :5]
        q2 = q[mj.jnt_qposadr[mj.eq_obj2id[e]]] if mj.eq_obj2id[e] >= 0 else 0.0
        q[mj.jnt_qposadr[mj.eq_obj1id[e]]] = sum(c[k] * q2**k for k in range(5))
    return q
