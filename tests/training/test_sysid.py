"""The white-box rung (pipeline.training.sysid): a prior MJCF fitted to noisy observed q with mujoco.sysid."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from helpers import JOINT_TRUTH, SIGMA, joint_prior
from pipeline import load
from pipeline.data.dataset import Dataset, DatasetError
from pipeline.data.sensors import estimate_state
from pipeline.training.sysid import AT_BOUND, CORRELATED, WIDE, SysidConfig, fit, fitted, flags


def test_a_state_estimate_is_exact_on_a_quadratic_and_refuses_short_windows():
    dt, t = 0.01, 0.01 * np.arange(9)
    q = np.stack([0.3 + 2.0 * t - 5.0 * t**2, -1.0 + 0.5 * t**2], axis=1)
    for at in (0, 4, 8):
        value, rate = estimate_state(q, dt, at)
        np.testing.assert_allclose(value, q[at], rtol=0, atol=1e-12)
        np.testing.assert_allclose(rate, [2.0 - 10.0 * t[at], 1.0 * t[at]], rtol=0, atol=1e-10)
    with pytest.raises(ValueError, match="at least 3 records"):
        estimate_state(q[:2], dt)
    with pytest.raises(ValueError, match="at must be a sample"):
        estimate_state(q, dt, at=9)


def test_sysid_recovers_the_joint_from_noisy_angles_and_a_prior_20_percent_off(noisy_joint):
    prior = joint_prior(1.2 * JOINT_TRUTH["stiffness"], 0.8 * JOINT_TRUTH["damping"], 1.15 * JOINT_TRUTH["armature"])
    with Dataset(noisy_joint) as ds:
        result = fit(prior, ds, SysidConfig(trajectories=4, gains=False, rollout_threads=2, observations="q",
                                            friction=("hinge",)))
    by_name = {p.name: p for p in result.parameters}
    for attribute, truth in JOINT_TRUTH.items():
        p = by_name[f"hinge.{attribute}"]
        assert abs(p.value / truth - 1) < 0.02, (attribute, p.value)  # within 2 %, from 15-20 % off
        assert abs(p.value - truth) < p.interval and not p.flags  # inside its 95 % interval, identified
    friction = by_name["hinge.frictionloss"]  # declared where the joint has none: not told apart from zero
    assert friction.prior == 0 and WIDE in friction.flags and friction.value < friction.interval  # zero within it
    assert SIGMA * 0.8 < result.rms_residual < SIGMA * 1.3  # what is left is the sensors' noise
    fitted = mujoco.MjModel.from_xml_string(result.xml)  # the checkpointable fit: MJCF, MuJoCo's own rollouts
    assert abs(fitted.jnt_stiffness[0] / JOINT_TRUTH["stiffness"] - 1) < 0.02


def test_the_gain_that_scales_every_parameter_is_flagged_as_not_identified(noisy_joint):
    # Without gravity or link inertia, scaling J, B, K, friction and the motor's gear together leaves the
    # motion as it is: the data fixes their ratios only.
    with Dataset(noisy_joint) as ds:
        result = fit(load("joint").xml, ds, SysidConfig(trajectories=3, gains=True, rollout_threads=2,
                                                          max_iters=10, observations="q"))
    by_name = {p.name: p for p in result.parameters}
    assert set(by_name) == {"hinge.stiffness", "hinge.damping", "hinge.armature", "torque.gear"}
    gear = by_name["torque.gear"]
    assert CORRELATED in gear.flags and "hinge.stiffness" in gear.correlated_with
    assert CORRELATED in by_name["hinge.stiffness"].flags
    assert result.rms_residual < SIGMA * 1.3  # the motion is fitted all the same


def test_flags_from_intervals_and_correlations():
    values, lo, hi = np.array([1.0, 2.0, 0.0]), np.array([0.5, 0.5, 0.0]), np.array([4.0, 8.0, 1.0])
    intervals = np.array([0.1, 1.5, 0.01])
    covariance = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    out = flags(values, lo, hi, intervals, covariance, ["a", "b", "c"])
    assert out == [((), ()), ((WIDE,), ()), ((AT_BOUND, WIDE), ())]
    covariance[0, 1] = covariance[1, 0] = 0.99
    assert flags(values, lo, hi, intervals, covariance, ["a", "b", "c"])[0] == ((CORRELATED,), ("b",))
    assert flags(values, lo, hi, np.array([np.inf, 0.1, 0.1]), np.eye(3), ["a", "b", "c"])[0][0] == (WIDE,)


def test_bad_input_is_refused_in_one_line(noisy_joint, joint_h5):
    with Dataset(joint_h5) as ds, pytest.raises(DatasetError, match=r"has no observations \(q_obs\).*--noise") as err:
        fit(load("joint").xml, ds, SysidConfig(observations="q"))
    assert "\n" not in str(err.value)
    with Dataset(noisy_joint) as ds, pytest.raises(ValueError, match="the prior has joints"):
        fit(load("finger").xml, ds)
    slower = mujoco.MjSpec.from_string(load("joint").xml)
    slower.option.timestep = 0.002
    with Dataset(noisy_joint) as ds, pytest.raises(ValueError, match="gives records every 0.02 s"):
        fit(slower.to_xml(), ds)
    with pytest.raises(ValueError, match="split must be one of"):
        SysidConfig(split="training")
    with pytest.raises(ValueError, match="unknown observations 'qdot': expected one of"):
        SysidConfig(observations="qdot")
    with pytest.raises(ValueError, match="window >= 3"):
        SysidConfig(window=2)


def test_parameters_behind_an_equality_are_held_at_the_prior():
    # q_dip = 0.7 q_pip: dip's K, B, J, friction and the pip-dip coupling act on q_pip only, through one
    # combination with pip's own (K_pip + 0.49 K_dip + 0.09 k_pd): pip's values are fitted, theirs held.
    spec = mujoco.MjSpec.from_string(load("finger").xml)
    fit_list, held = fitted(spec, SysidConfig())
    names = {p.name for p in fit_list}
    behind = {h.name for h in held if "absorbs" in h.reason}
    assert behind == {"dip.stiffness", "dip.damping", "dip.armature", "dip.frictionloss", "couple_pip_dip.stiffness",
                      "couple_pip_dip.damping"}
    assert {h.name for h in held} - behind == {"mcp_abd.frictionloss", "mcp.frictionloss", "pip.frictionloss"}
    assert {"pip.stiffness", "mcp.damping", "couple_mcp_pip.stiffness", "flexor.gear"} <= names
    assert not names & {h.name for h in held}
    assert next(h for h in held if h.name == "dip.stiffness").value == 0.7  # the prior's own value
    assert not any(p.attribute == "gear" for p in fitted(spec, SysidConfig(gains=False))[0])
    joint = fitted(mujoco.MjSpec.from_string(load("joint").xml), SysidConfig())[1]  # no equality
    assert [h.name for h in joint] == ["hinge.frictionloss"] and "absorbs" not in joint[0].reason


def test_terms_the_prior_does_not_have_are_held_not_fitted_unless_declared():
    # The ideal mass-spring has no damping: a bound of [0 / f, 0 * f] would leave nothing to fit. Nor has it
    # friction: held at zero, and fitted within [0, friction_max] from friction_start where declared.
    spec = mujoco.MjSpec.from_string(load("mass_spring").xml)
    fit_list, held = fitted(spec, SysidConfig())
    assert {"hinge.damping", "hinge.frictionloss"} <= {h.name for h in held} and all(p.lo < p.hi for p in fit_list)
    assert {p.name for p in fit_list} == {"hinge.stiffness", "hinge.armature", "torque.gear"}
    declared = {p.name: p for p in fitted(spec, SysidConfig(friction=("hinge",), friction_max=0.02,
                                                             friction_start=0.002))[0]}
    friction = declared["hinge.frictionloss"]
    assert (friction.prior, friction.lo, friction.hi, friction.start) == (0.0, 0.0, 0.02, 0.002)


def test_intervals_do_not_depend_on_the_units_a_parameter_is_written_in():
    # The same fit with one parameter in units a billion times larger (N/m beside kg m^2, say): its interval
    # scales with it, and nobody's turns infinite, where mujoco.sysid's own counts the small eigenvalue as zero.
    from mujoco import sysid

    from pipeline.training.sysid import scaled_intervals

    rng = np.random.default_rng(0)
    jac, residuals = rng.standard_normal((200, 4)), [0.01 * rng.standard_normal(200)]
    covariance, intervals = scaled_intervals(residuals, jac)
    own_covariance, own = sysid.calculate_intervals(residuals, jac)
    np.testing.assert_allclose(intervals, own, rtol=1e-12)
    np.testing.assert_allclose(covariance, own_covariance, rtol=1e-10)
    units = np.array([1.0, 1.0, 1e-9, 1.0])  # d residual / d parameter 2 shrinks as its unit grows
    assert np.isinf(sysid.calculate_intervals(residuals, jac * units)[1][2])
    np.testing.assert_allclose(scaled_intervals(residuals, jac * units)[1] * units, own, rtol=1e-9)
    jac[:, 1] = 0  # a parameter with no effect is not identified
    assert np.isinf(scaled_intervals(residuals, jac)[1][1])
