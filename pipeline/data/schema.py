"""What each stored array means: its units and the names along its last axis, read from the model.

A dataset file carries these as attributes of every per-sample array (schema version 2), so that
whoever opens it without this package (h5py, a LeRobot export, a spreadsheet) knows that ``q`` is
in rad and which joint each column is. Nothing here is typed per model: a hinge's position is in
rad and a slide's in m, a tendon motor's control is a tension in N, because MuJoCo says so.
"""

from __future__ import annotations

import json

import mujoco
import numpy as np

from pipeline.sim import constraints
from pipeline.sim.models import actuator_names, joint_names
from pipeline.sim.simulate import STATE_SPEC, state_layout

# What a real finger's sensors give, stored beside the exact arrays (``pipeline.data.sensors``): each joint's encoder
# angle, the independent joints' columns of it, the controls as observed.
Q_OBS, Q_OBS_IND, CTRL_OBS = "q_obs", "q_obs_ind", "ctrl_obs"

SCHEMA_VERSION = 2  # the layout of docs/data.md that ``pipeline.data.writer`` writes and ``dataset.Dataset`` reads


class DatasetError(ValueError):
    """A dataset file that cannot be read as this schema, or written (one-line message naming the file)."""


_HINGE, _SLIDE = int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)
# Per quantity of a hinge dof and of a slide dof.
_DOF_UNITS = {
    "position": ("rad", "m"),
    "velocity": ("rad/s", "m/s"),
    "acceleration": ("rad/s^2", "m/s^2"),
    "momentum": ("N m s", "N s"),
    "force": ("N m", "N"),  # a generalised force; also dp/dt
}
_QUANTITY = {
    "q": "position", Q_OBS: "position", "qdot": "velocity", "qacc": "acceleration", "p": "momentum", "pdot": "force",
    "qfrc_passive": "force", "qfrc_actuator": "force", "qfrc_bias": "force", "qfrc_constraint": "force",
}
SCALAR_UNITS = {"energy_kinetic": "J", "energy_potential": "J", "time": "s"}


def _dof_unit(mj: mujoco.MjModel, joint: int, quantity: str) -> str:
    hinge, slide = _DOF_UNITS[quantity]
    return slide if int(mj.jnt_type[joint]) == _SLIDE else hinge


def _length_is_angle(mj: mujoco.MjModel, actuator: int) -> bool:
    """Whether an actuator's transmission length is an angle: a hinge, or a fixed tendon over hinges."""
    kind, target = int(mj.actuator_trntype[actuator]), int(mj.actuator_trnid[actuator, 0])
    if kind in (int(mujoco.mjtTrn.mjTRN_JOINT), int(mujoco.mjtTrn.mjTRN_JOINTINPARENT)):
        return int(mj.jnt_type[target]) == _HINGE
    if kind == int(mujoco.mjtTrn.mjTRN_TENDON):
        start, count = int(mj.tendon_adr[target]), int(mj.tendon_num[target])
        wraps = range(start, start + count)
        fixed = all(int(mj.wrap_type[w]) == int(mujoco.mjtWrap.mjWRAP_JOINT) for w in wraps)
        return fixed and all(int(mj.jnt_type[mj.wrap_objid[w]]) == _HINGE for w in wraps)
    if kind == int(mujoco.mjtTrn.mjTRN_SITE):
        return not np.any(mj.actuator_gear[actuator, :3]) and bool(np.any(mj.actuator_gear[actuator, 3:]))
    return False


def control_units(mj: mujoco.MjModel) -> list[str]:
    """Each actuator's control unit: a force or torque for a motor (gain and gear taken as
    dimensionless, MJCF's convention), a length or angle for a position servo, its rate for a
    velocity servo, 1 for a muscle's activation, and "" where the actuator's type says nothing."""
    out = []
    for a in range(mj.nu):
        angle = _length_is_angle(mj, a)
        dyn, gain, bias = int(mj.actuator_dyntype[a]), int(mj.actuator_gaintype[a]), int(mj.actuator_biastype[a])
        if gain == int(mujoco.mjtGain.mjGAIN_MUSCLE):
            out.append("1")
        elif dyn != int(mujoco.mjtDyn.mjDYN_NONE) or gain != int(mujoco.mjtGain.mjGAIN_FIXED):
            out.append("")
        elif bias == int(mujoco.mjtBias.mjBIAS_NONE):
            out.append("N m" if angle else "N")
        elif bias == int(mujoco.mjtBias.mjBIAS_AFFINE) and mj.actuator_biasprm[a, 1] < 0:
            out.append("rad" if angle else "m")  # position servo: force = kp (ctrl - length)
        elif bias == int(mujoco.mjtBias.mjBIAS_AFFINE) and mj.actuator_biasprm[a, 2] < 0:
            out.append("rad/s" if angle else "m/s")  # velocity servo: force = kv (ctrl - velocity)
        else:
            out.append("")
    return out


def describe(mj: mujoco.MjModel, key: str, red: constraints.Reduction | None = None) -> dict[str, str | list[str]]:
    """The ``units`` and ``names`` attributes of a stored array.

    Per-dof arrays get a unit and a joint name per column; ``*_ind`` arrays those of the
    independent joints; ``ctrl`` the actuators'; energies and ``time`` a single unit and no names;
    ``initial_state`` its ``state_spec`` (the ``mjtState`` bits) and the layout of its components.

    Raises:
        KeyError: an array this schema does not describe.
    """
    if key == "initial_state":
        return {"state_spec": int(STATE_SPEC), "state_spec_name": STATE_SPEC.name,
                "layout": json.dumps(state_layout(mj, STATE_SPEC))}
    if key in SCALAR_UNITS:
        return {"units": SCALAR_UNITS[key]}
    if key in ("ctrl", CTRL_OBS):
        return {"units": control_units(mj), "names": actuator_names(mj)}
    base = key.removesuffix("_ind")
    if base not in _QUANTITY:
        raise KeyError(f"no units known for array {key!r}")
    jnames = joint_names(mj)
    if key.endswith("_ind"):
        red = constraints.reduction(mj) if red is None else red
        joints = [int(j) for j in red.independent]
    else:  # hinge and slide joints only (models.check_supported): one qpos and one dof each, in dof order
        joints = [int(mj.dof_jntid[d]) for d in range(mj.nv)]
    return {"units": [_dof_unit(mj, j, _QUANTITY[base]) for j in joints], "names": [jnames[j] for j in joints]}
