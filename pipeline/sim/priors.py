"""A prior MJCF: what the user knows of the mechanism, checked against a dataset's model, and its passive
mechanics read at its reference pose (what ``physical``'s form can hold of it)."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from pipeline.sim.models import actuator_names, couplings, from_xml, joint_names, tendon_names

TINY = 1e-12  # a passive term the MJCF lacks: physical's parameters are positive (log-parametrised)


def mismatch(prior: mujoco.MjModel, model: mujoco.MjModel) -> str | None:
    """The first difference between a prior's joints, tendons and actuators and a dataset model's, or None."""
    for what, names in (("joints", joint_names), ("tendons", tendon_names), ("actuators", actuator_names)):
        a, b = names(prior), names(model)
        if len(a) != len(b):
            return f"the prior has {len(a)} {what}, the dataset's model {len(b)} ({b})"
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            if x != y:
                return f"the prior's {what[:-1]} {k} is {x!r}, the dataset's model's {y!r}"
    return None


@dataclasses.dataclass(frozen=True)
class Passive:
    """An MJCF's mechanics at its reference pose (qpos0, at rest), in physical units, per independent coordinate
    where a constraint matrix A (q_full = A q) is given.

    Attributes:
        inertia: the mass matrix's diagonal at each joint (armature and the links' inertia there).
        stiffness, damping: each joint's.
        coupling_stiffness, coupling_damping: each coupling tendon's (``models.couplings`` order).
        gains: (n, m) A^T dtau/du, the actuators' generalised force per unit control, row-major.
        force: A^T times minus gravity's generalised force at rest.

    What this form cannot hold (off-diagonal inertia, its and gravity's change with q, friction, slack) is
    left to a learned correction.
    """

    inertia: tuple[float, ...]
    stiffness: tuple[float, ...]
    damping: tuple[float, ...]
    coupling_stiffness: tuple[float, ...]
    coupling_damping: tuple[float, ...]
    gains: tuple[float, ...]
    force: tuple[float, ...]


def passive(xml: str, constraint: np.ndarray | None) -> Passive:
    """A prior's ``Passive`` mechanics, each positive term at least ``TINY``."""
    mj = from_xml(xml)
    mj.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CLAMPCTRL  # a unit control on either side of its range
    d = mujoco.MjData(mj)
    mujoco.mj_forward(mj, d)
    mass = np.zeros((mj.nv, mj.nv))
    mujoco.mj_fullM(mj, d, mass)
    gravity = -d.qfrc_bias.copy()  # at rest: gravity's generalised force alone
    gains = np.zeros((mj.nv, mj.nu))
    for j in range(mj.nu):
        d.ctrl[:] = 0
        d.ctrl[j] = 1.0
        mujoco.mj_forward(mj, d)
        gains[:, j] = d.qfrc_actuator
    a = np.eye(mj.nv) if constraint is None else np.asarray(constraint)
    joints = [mj.jnt_dofadr[j] for j in range(mj.njnt)]
    cs = couplings(mj)
    return Passive(inertia=tuple(np.maximum(np.diag(mass)[joints], TINY)),
                   stiffness=tuple(np.maximum(mj.jnt_stiffness, TINY)),
                   damping=tuple(np.maximum(mj.dof_damping[joints], TINY)),
                   coupling_stiffness=tuple(max(c.stiffness, TINY) for c in cs),
                   coupling_damping=tuple(max(c.damping, TINY) for c in cs),
                   gains=tuple((a.T @ gains).ravel()), force=tuple(a.T @ gravity))
