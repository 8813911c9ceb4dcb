"""One wrapper over a compiled model: M(q), momenta and energies against MuJoCo's own numbers and closed forms."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from helpers import random_qpos
from pipeline import load
from pipeline.data.dataset import Dataset
from pipeline.sim.mechanics import Mechanics, slowest_period
from pipeline.sim.models import conservative, couplings, joint_parameters


def test_momentum_and_energies_match_independent_computation(model_name):
    mech = Mechanics(load(model_name).mj)
    mj, data = mech.mj, mech.data
    rng = np.random.default_rng(5)
    for _ in range(5):
        q, v = random_qpos(mj, rng), rng.normal(0, 1, mj.nv)
        mech.set_state(q, v)
        M = mech.mass_matrix()
        np.testing.assert_allclose(M, M.T, atol=1e-15)
        assert np.all(np.linalg.eigvalsh(M) > 0)
        assert np.all(np.diag(M) >= mj.dof_armature)
        np.testing.assert_allclose(mech.momentum(), M @ v, rtol=1e-12, atol=1e-15)
        assert mech.kinetic_energy() == pytest.approx(0.5 * v @ M @ v, rel=1e-12)
        # potential: joint springs + coupling springs + gravity, from compiled values
        springs = sum(0.5 * p.stiffness * data.joint(p.name).qpos[0] ** 2 for p in joint_parameters(mj))
        for c in couplings(mj):
            springs += 0.5 * c.stiffness * (data.joint(c.joint_j).qpos[0] - data.joint(c.joint_i).qpos[0]) ** 2
        gravity = -float(np.sum(mj.body_mass[:, None] * data.xipos * mj.opt.gravity))
        assert mech.potential_energy() == pytest.approx(springs + gravity, rel=1e-10, abs=1e-12)
        assert mech.total_energy() == pytest.approx(float(data.energy.sum()), rel=1e-12)
        # the batched, position-stages-only M(q) is mj_fullM's after a full mj_forward
        np.testing.assert_array_equal(mech.masses(q[None])[0], M)


def test_constant_mass_shortcut_equals_the_full_computation():
    mech = Mechanics(load("joint").mj)
    assert mech.constant_mass and not Mechanics(load("finger").mj).constant_mass
    qpos = np.linspace(-2, 2, 5)[:, None]
    full = np.empty((5, 1, 1))
    for s, q in enumerate(qpos):
        mech.set_state(q, np.zeros(1))
        full[s] = mech.mass_matrix()
    np.testing.assert_array_equal(mech.masses(qpos), full)
    assert mech.masses(np.empty((0, 1))).shape == (0, 1, 1)


def test_energies_along_a_trajectory_are_mujocos_and_nan_where_diverged():
    mech = Mechanics(load("finger").mj)
    rng = np.random.default_rng(3)
    qpos = np.array([random_qpos(mech.mj, rng) for _ in range(4)])
    qvel = rng.normal(0, 1, (4, mech.mj.nv))
    qpos[2, 0] = np.nan
    e = mech.energies(qpos, qvel)
    data = mujoco.MjData(mech.mj)
    for k in (0, 1, 3):
        data.qpos[:], data.qvel[:] = qpos[k], qvel[k]
        mujoco.mj_forward(mech.mj, data)
        np.testing.assert_allclose([e.potential[k], e.kinetic[k]], data.energy, rtol=1e-12, atol=1e-15)
    assert np.isnan(e.potential[2]) and np.isnan(e.total[2])
    assert mech.energies(qpos).kinetic is None and mech.energies(qpos).total is None


def test_an_unenergised_model_is_copied_not_changed():
    bare = mujoco.MjModel.from_xml_string(load("joint").xml.replace('energy="enable"', 'energy="disable"'))
    mech = Mechanics(bare)
    assert not bare.opt.enableflags & mujoco.mjtEnableBit.mjENBL_ENERGY and mech.mj is not bare
    mech.set_state(np.array([0.5]), np.array([0.0]))
    assert mech.potential_energy() == pytest.approx(0.5 * 1.294 * 0.25, rel=1e-12)


def test_by_name_labels_dofs_and_rejects_a_wrong_shape():
    mech = Mechanics(load("finger").mj)
    assert mech.by_name(np.arange(4.0)) == {"mcp_abd": 0.0, "mcp": 1.0, "pip": 2.0, "dip": 3.0}
    with pytest.raises(ValueError, match=r"shape \(4,\), got \(3,\)"):
        mech.by_name(np.zeros(3))


def test_reduced_states_map_back_to_mujoco_qpos_and_qvel(finger_h5):
    ds = Dataset(finger_h5)
    a = ds.read("test", ["q", "qdot", "q_ind", "p_ind"], trajectories=slice(0, 1))
    qpos, qvel = Mechanics(load("finger").mj, reduced=True).full_state(a["q_ind"][0], a["p_ind"][0])
    np.testing.assert_allclose(qpos, a["q"][0], atol=1e-3)  # the soft equality's residual
    np.testing.assert_allclose(qvel, a["qdot"][0], atol=2e-2 * np.abs(a["qdot"]).max())
    np.testing.assert_array_equal(qpos[:, 3], 0.7 * qpos[:, 2])  # exactly on the manifold


def test_full_coordinates_invert_p_equals_m_qdot():
    mech = Mechanics(load("finger").mj)
    rng = np.random.default_rng(4)
    qpos = np.array([random_qpos(mech.mj, rng) for _ in range(3)])
    qvel = rng.normal(0, 1, (3, mech.mj.nv))
    p = np.einsum("sij,sj->si", mech.masses(qpos), qvel)
    back_q, back_v = mech.full_state(qpos, p)
    np.testing.assert_array_equal(back_q, qpos)
    np.testing.assert_allclose(back_v, qvel, rtol=1e-10, atol=1e-12)


def test_q_p_coordinates_need_hinges_and_slides():
    ball = mujoco.MjModel.from_xml_string('<mujoco><worldbody><body><joint type="ball"/><geom size="0.1"/></body>'
                                          "</worldbody></mujoco>")
    with pytest.raises(ValueError, match="hinge and slide joints only"):
        Mechanics(ball).full_state(np.zeros((1, 1)), np.zeros((1, 1)))


def test_slowest_period_is_the_closed_form_and_the_mjcf_parameters_eigenvalue():
    joint = load("joint").mj
    assert slowest_period(joint) == pytest.approx(2 * np.pi * np.sqrt(0.523 / 1.294), rel=1e-6)
    # the conservative finger without gravity: K v = w^2 M v with the MJCF's own K_i and k_ij
    mj = conservative(load("finger")).mj
    mj.opt.gravity[:] = 0
    names = [p.name for p in joint_parameters(mj)]
    K = np.diag([p.stiffness for p in joint_parameters(mj)])
    for c in couplings(mj):
        d = np.zeros(len(names))
        d[names.index(c.joint_i)], d[names.index(c.joint_j)] = -1.0, 1.0
        K += c.stiffness * np.outer(d, d)
    M = Mechanics(mj).masses(mj.qpos0[None])[0]
    w = np.sqrt(np.linalg.eigvals(np.linalg.solve(M, K)).real.min())
    assert slowest_period(mj) == pytest.approx(2 * np.pi / w, rel=1e-6)


def test_slowest_period_counts_gravity_as_stiffness():
    # A point mass on a massless rod hanging below its hinge: w = sqrt(g / l).
    pendulum = mujoco.MjModel.from_xml_string("""
<mujoco><option gravity="0 0 -9.81"/><worldbody>
  <body><joint name="swing" axis="0 1 0"/><geom type="sphere" size="0.001" pos="0 0 -0.5" mass="1"/></body>
</worldbody></mujoco>""")
    assert slowest_period(pendulum) == pytest.approx(2 * np.pi * np.sqrt(0.5 / 9.81), rel=1e-3)
    free = mujoco.MjModel.from_xml_string('<mujoco><option gravity="0 0 0"/><worldbody><body><joint/>'
                                          '<geom size="0.1"/></body></worldbody></mujoco>')
    with pytest.raises(ValueError, match="no restoring force"):
        slowest_period(free)
