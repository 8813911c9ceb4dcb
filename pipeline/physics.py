"""Canonical momentum and energies of a MuJoCo model, as small pure functions.

All quantities are MuJoCo's own: the mass matrix includes armature, the potential energy
is gravity plus joint and tendon springs (``d.energy[0]``), the kinetic energy is
1/2 q'^T M(q) q' (``d.energy[1]``). Constraint and actuator energy are not counted.
"""

from __future__ import annotations

import mujoco
import numpy as np

from pipeline.models import joint_names


def set_state(mj: mujoco.MjModel, data: mujoco.MjData, qpos: np.ndarray, qvel: np.ndarray) -> None:
    """Writes (qpos, qvel) into ``data`` and runs ``mj_forward`` so that derived fields are current."""
    data.qpos[:] = qpos
    data.qvel[:] = qvel
    mujoco.mj_forward(mj, data)


def mass_matrix(mj: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """Dense joint-space inertia M(q), shape (nv, nv), kg m^2, armature included.

    ``data`` must be current (after ``mj_forward`` or ``set_state``).
    """
    mass = np.zeros((mj.nv, mj.nv))
    mujoco.mj_fullM(mj, data, mass)
    return mass


def momentum(mj: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """Canonical momentum p = M(q) q', shape (nv,), N m s for hinges."""
    out = np.zeros(mj.nv)
    mujoco.mj_mulM(mj, data, out, data.qvel)
    return out


def kinetic_energy(mj: mujoco.MjModel, data: mujoco.MjData) -> float:
    """1/2 q'^T M(q) q' (J)."""
    return float(0.5 * data.qvel @ momentum(mj, data))


def potential_energy(mj: mujoco.MjModel, data: mujoco.MjData) -> float:
    """Gravity plus joint and tendon spring energy (J), MuJoCo's ``energy[0]``.

    Requires the energy flag, which ``pipeline.models.load`` enables.
    """
    if not mj.opt.enableflags & int(mujoco.mjtEnableBit.mjENBL_ENERGY):
        raise ValueError("potential energy needs <flag energy='enable'/>; load the model with pipeline.load")
    return float(data.energy[0])


def total_energy(mj: mujoco.MjModel, data: mujoco.MjData) -> float:
    """Kinetic plus potential energy (J)."""
    return kinetic_energy(mj, data) + potential_energy(mj, data)


def by_name(mj: mujoco.MjModel, values: np.ndarray) -> dict[str, float]:
    """Labels a per-dof vector (such as ``momentum``) with joint names (hinge and slide joints)."""
    values = np.asarray(values)
    if values.shape != (mj.nv,):
        raise ValueError(f"expected a vector of shape ({mj.nv},), got {values.shape}")
    return {
        name: float(values[mj.jnt_dofadr[j]])
        for j, name in enumerate(joint_names(mj))
        if int(mj.jnt_type[j]) in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
    }
