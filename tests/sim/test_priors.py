"""A prior MJCF: checked against a dataset's model, and its passive mechanics read at the reference pose."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline import load
from pipeline.sim import priors


def test_the_prior_is_read_from_the_mjcf_in_physical_units():
    import mujoco

    xml = load("joint").xml
    start = priors.passive(xml, None)
    mj = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(mj)
    mujoco.mj_forward(mj, d)
    mass = np.zeros((1, 1))
    mujoco.mj_fullM(mj, d, mass)
    assert start.stiffness == pytest.approx((1.294,)) and start.damping == pytest.approx((0.847,))
    assert start.inertia == pytest.approx((mass[0, 0],)) and mass[0, 0] >= 0.523  # armature and the link's inertia
    assert start.gains == pytest.approx((mj.actuator_gear[0, 0],))  # a motor on the hinge: its gear
    assert start.coupling_stiffness == () and start.force == pytest.approx((0.0,))  # no coupling, no gravity


def test_a_prior_of_other_joints_tendons_or_actuators_is_named_by_its_first_difference(tmp_path):
    from pipeline.runs.prior import resolve

    joint, finger = load("joint"), load("finger")
    assert priors.mismatch(joint.mj, joint.mj) is None
    assert priors.mismatch(finger.mj, joint.mj) == "the prior has 4 joints, the dataset's model 1 (['hinge'])"
    renamed = tmp_path / "p.xml"
    renamed.write_text(load("joint").xml.replace('"hinge"', '"knee"'))
    with pytest.raises(ValueError, match=r"--prior .*p.xml does not fit d.h5: the prior's joint 0 is 'knee'") as err:
        resolve(renamed, joint.xml, data="d.h5")
    assert "\n" not in str(err.value)
