"""The models obey the physics they claim: closed forms, passive forces, energy, couplings."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from helpers import random_ctrl, random_qpos, satisfy_equalities
from pipeline import load
from pipeline.sim.mechanics import Mechanics
from pipeline.sim.models import couplings, equality_couplings, joint_parameters


def set_state(mj: mujoco.MjModel, data: mujoco.MjData, qpos: np.ndarray, qvel: np.ndarray) -> None:
    data.qpos[:], data.qvel[:] = qpos, qvel
    mujoco.mj_forward(mj, data)


def total_energy(data: mujoco.MjData) -> float:
    return float(data.energy.sum())  # MuJoCo's own potential plus kinetic energy


def _damped_oscillator(t, q0, v0, J, B, K, tau=0.0):
    """Closed-form solution of J q'' + B q' + K q = tau (underdamped)."""
    w0 = np.sqrt(K / J)
    zeta = B / (2 * np.sqrt(K * J))
    assert zeta < 1
    wd = w0 * np.sqrt(1 - zeta**2)
    qs = tau / K
    a = q0 - qs
    b = (v0 + zeta * w0 * a) / wd
    return qs + np.exp(-zeta * w0 * t) * (a * np.cos(wd * t) + b * np.sin(wd * t))


@pytest.mark.parametrize("q0,v0", [(0.5, 0.0), (-1.0, 2.0), (0.0, -3.0), (2.5, 1.0)])
def test_joint_free_response_matches_closed_form(q0, v0):
    mj = load("joint").mj
    assert mj.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4 and mj.opt.timestep == 1e-3
    data = mujoco.MjData(mj)
    data.qpos[0], data.qvel[0] = q0, v0
    mujoco.mj_forward(mj, data)
    J = Mechanics(mj).masses(data.qpos[None])[0, 0, 0]  # armature plus the link's negligible inertia
    B, K = mj.dof_damping[0], mj.jnt_stiffness[0]
    steps = 10_000
    q = np.empty(steps)
    for i in range(steps):
        mujoco.mj_step(mj, data)
        q[i] = data.qpos[0]
    t = mj.opt.timestep * np.arange(1, steps + 1)
    np.testing.assert_allclose(q, _damped_oscillator(t, q0, v0, J, B, K), rtol=0, atol=1e-8)


def test_joint_parameters_are_the_papers():
    (p,) = joint_parameters(load("joint").mj)
    np.testing.assert_allclose([p.inertia, p.damping, p.stiffness], [0.523, 0.847, 1.294], rtol=1e-8)


def test_joint_constant_torque_follows_the_forced_closed_form_and_settles_at_tau_over_k():
    mj = load("joint").mj
    data = mujoco.MjData(mj)
    J = Mechanics(mj).masses(data.qpos[None])[0, 0, 0]
    B, K = mj.dof_damping[0], mj.jnt_stiffness[0]
    tau = 0.7
    data.actuator("torque").ctrl = tau
    steps = 40_000  # 40 s: the envelope exp(-B/2J t) is below 1e-13
    q = np.empty(steps)
    for i in range(steps):
        mujoco.mj_step(mj, data)
        q[i] = data.joint("hinge").qpos[0]
    t = mj.opt.timestep * np.arange(1, steps + 1)
    # along the way it follows the forced closed form from rest ...
    np.testing.assert_allclose(q, _damped_oscillator(t, 0.0, 0.0, J, B, K, tau=tau), rtol=0, atol=1e-8)
    # ... and ends at the static deflection tau / K, at rest
    np.testing.assert_allclose(q[-1], tau / K, atol=1e-10)
    assert abs(data.joint("hinge").qvel[0]) < 1e-10


@pytest.mark.parametrize("name", ["finger", "hand"])
def test_passive_force_is_springs_dampers_and_eq4_couplings(name):
    mj = load(name).mj
    # Only the coupling tendons carry springs or dampers; otherwise the formula below is incomplete.
    coupled = {c.name for c in couplings(mj)}
    for t in range(mj.ntendon):
        if mj.tendon(t).name not in coupled:
            assert mj.tendon_stiffness[t] == 0 and mj.tendon_damping[t] == 0
    rng = np.random.default_rng(0)
    data = mujoco.MjData(mj)
    for _ in range(20):
        q, v = random_qpos(mj, rng), rng.normal(0, 2, mj.nv)
        set_state(mj, data, q, v)
        expected = {}
        for p in joint_parameters(mj):
            jq, jv = data.joint(p.name).qpos[0], data.joint(p.name).qvel[0]
            spring0 = mj.qpos_spring[mj.joint(p.name).qposadr[0]]
            expected[p.name] = -p.stiffness * (jq - spring0) - p.damping * jv
        for c in couplings(mj):
            qi, qj = data.joint(c.joint_i).qpos[0], data.joint(c.joint_j).qpos[0]
            vi, vj = data.joint(c.joint_i).qvel[0], data.joint(c.joint_j).qvel[0]
            tau_ij = c.stiffness * (qj - qi) + c.damping * (vj - vi)  # paper eq. 4, torque on i
            expected[c.joint_i] += tau_ij
            expected[c.joint_j] -= tau_ij
        got = Mechanics(mj).by_name(data.qfrc_passive)
        for joint, value in expected.items():
            assert got[joint] == pytest.approx(value, abs=1e-10), joint


def test_hand_whole_sum_of_eq5_holds():
    """Internal coupling torques cancel: sum_i qfrc_passive_i = sum_i (-K_i q_i - B_i q_i')."""
    mj = load("hand").mj
    rng = np.random.default_rng(1)
    data = mujoco.MjData(mj)
    params = joint_parameters(mj)
    for _ in range(10):
        set_state(mj, data, random_qpos(mj, rng), rng.normal(0, 2, mj.nv))
        own = sum(-p.stiffness * data.joint(p.name).qpos[0] - p.damping * data.joint(p.name).qvel[0] for p in params)
        assert data.qfrc_passive.sum() == pytest.approx(own, abs=1e-10)


def _conservative(mj: mujoco.MjModel) -> mujoco.MjModel:
    """No damping or dry friction anywhere, no equality, no joint limits (soft constraints dissipate)."""
    mj = mj.__copy__()
    mj.dof_damping[:] = 0
    mj.tendon_damping[:] = 0
    mj.dof_frictionloss[:] = 0
    mj.tendon_frictionloss[:] = 0
    mj.eq_active0[:] = 0
    mj.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_LIMIT
    return mj


def _free_energy(mj: mujoco.MjModel, q0: np.ndarray, v0: np.ndarray, seconds: float) -> np.ndarray:
    data = mujoco.MjData(mj)
    set_state(mj, data, q0, v0)
    energy = [total_energy(data)]
    for _ in range(round(seconds / mj.opt.timestep)):
        mujoco.mj_step(mj, data)
        mujoco.mj_forward(mj, data)  # mj_step's energy is of the state before the step
        energy.append(total_energy(data))
    return np.array(energy)


def _has_deadband(mj: mujoco.MjModel) -> bool:
    """A tendon spring with a deadband (slack): its potential is only once differentiable at the band's ends."""
    lo, hi = mj.tendon_lengthspring[:, 0], mj.tendon_lengthspring[:, 1]
    return bool(np.any((lo < hi) & (mj.tendon_stiffness > 0)))


def _drift(mj: mujoco.MjModel) -> float:
    rng = np.random.default_rng(2)
    energy = _free_energy(mj, random_qpos(mj, rng), rng.normal(0, 1, mj.nv), seconds=10.0)
    return float(np.abs(energy - energy[0]).max() / abs(energy[0]))


def test_energy_conserved_without_damping(model_name):
    mj = _conservative(load(model_name).mj)
    if not _has_deadband(mj):
        assert (drift := _drift(mj)) < 1e-6, f"relative energy drift {drift:.2e}"
        return
    # A slack tendon's kinks cost RK4 its order where they are crossed, so the drift is the integrator's,
    # not a leak: it must vanish as the step does, at least like the step itself.
    drifts = []
    for factor in (1, 2, 4):
        fine = mj.__copy__()
        fine.opt.timestep = mj.opt.timestep / factor
        drifts.append(_drift(fine))
    assert drifts[0] < 1e-5 and drifts[1] < drifts[0] / 2 and drifts[2] < drifts[1] / 2, drifts


def test_energy_never_increases_with_damping(model_name):
    # Dry friction is a soft constraint whose stored energy MuJoCo's energy leaves out (so the total can rise
    # slightly in a step): the viscous dissipation is checked without it, the friction's by
    # test_dry_friction_dissipates.
    mj = load(model_name).mj.__copy__()
    mj.dof_frictionloss[:] = 0
    mj.tendon_frictionloss[:] = 0
    rng = np.random.default_rng(3)
    q0 = satisfy_equalities(mj, random_qpos(mj, rng, fraction=0.5))
    energy = _free_energy(mj, q0, np.zeros(mj.nv), seconds=3.0)
    if not (np.any(mj.dof_damping) or np.any(mj.tendon_damping)):  # the ideal mass-spring: it conserves instead
        drift = np.abs(energy - energy[0]).max() / abs(energy[0])
        assert drift < 1e-6, f"an undamped model's energy drifted by {drift:.2e}"
        return
    steps = np.diff(energy)
    assert steps.max() <= 1e-12 * abs(energy[0]), f"energy rose by {steps.max():.2e} J in one step"
    assert energy[-1] < 0.5 * energy[0]


def test_dry_friction_dissipates():
    """The plant's joint friction takes energy out of a free response on top of its damping."""
    mj = load("finger_plant").mj
    assert np.all(mj.dof_frictionloss > 0)
    smooth = mj.__copy__()
    smooth.dof_frictionloss[:] = 0
    rng = np.random.default_rng(4)
    q0 = satisfy_equalities(mj, random_qpos(mj, rng, fraction=0.5))
    with_friction, without = (_free_energy(m, q0, np.zeros(mj.nv), seconds=1.0) for m in (mj, smooth))
    assert with_friction[0] == without[0]
    assert with_friction[-1] < without[-1]


@pytest.mark.parametrize("name", ["finger", "hand"])
def test_equality_coupling_holds_under_actuation(name):
    mj = load(name).mj
    eqs = equality_couplings(mj)
    assert eqs
    rng = np.random.default_rng(4)
    data = mujoco.MjData(mj)
    worst = 0.0
    for t in range(3000):
        if t % 100 == 0:
            data.ctrl[:] = random_ctrl(mj, rng)
        mujoco.mj_step(mj, data)
        for e in eqs:
            q2 = data.joint(e.joint2).qpos[0]
            target = sum(c * q2**k for k, c in enumerate(e.polycoef))
            worst = max(worst, abs(data.joint(e.joint1).qpos[0] - target))
    assert worst < 1e-3, f"|q1 - poly(q2)| reached {worst:.2e} rad"


def _settle(mj: mujoco.MjModel, actuator: str, seconds: float = 3.0) -> mujoco.MjData:
    data = mujoco.MjData(mj)
    data.actuator(actuator).ctrl = mj.actuator(actuator).ctrlrange[1]
    for _ in range(round(seconds / mj.opt.timestep)):
        mujoco.mj_step(mj, data)
    return data


@pytest.mark.parametrize("prefix", ["", "index_", "thumb_"])
def test_flexor_flexes_and_extensor_extends(prefix):
    mj = load("finger" if not prefix else "hand").mj
    if prefix == "thumb_":
        flexion = ["thumb_cmc", "thumb_mcp", "thumb_ip"]
    else:
        flexion = [prefix + j for j in ("mcp", "pip", "dip")]
    for actuator in ("flexor", "extensor", "abductor", "adductor"):
        lo, hi = mj.actuator(prefix + actuator).ctrlrange
        assert lo == 0 and hi > 0, "tendon motors may only pull"
    rest = mujoco.MjData(mj)
    mujoco.mj_forward(mj, rest)
    for _ in range(3000):
        mujoco.mj_step(mj, rest)  # rest under gravity
    flexed, extended = _settle(mj, prefix + "flexor"), _settle(mj, prefix + "extensor")
    for joint in flexion:
        q0 = rest.joint(joint).qpos[0]
        assert flexed.joint(joint).qpos[0] > q0 + 0.1, f"flexor did not flex {joint}"
        assert extended.joint(joint).qpos[0] < q0 - 0.05, f"extensor did not extend {joint}"


def test_hand_size_and_inter_finger_coupling():
    mj = load("hand").mj
    assert mj.nv >= 20
    tendon_actuators = [a for a in range(mj.nu) if mj.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_TENDON]
    assert len(tendon_actuators) >= 10
    inter = [c for c in couplings(mj) if c.joint_i.split("_")[0] != c.joint_j.split("_")[0]]
    assert any({c.joint_i, c.joint_j} == {"ring_mcp", "little_mcp"} for c in inter)
    # Acting: pulling the little finger's flexor drags the ring MCP along, and less so without coupling.
    with_coupling = _settle(mj, "little_flexor").joint("ring_mcp").qpos[0]
    free = mj.__copy__()
    for c in inter:
        free.tendon_stiffness[mj.tendon(c.name).id] = 0
        free.tendon_damping[mj.tendon(c.name).id] = 0
    without = _settle(free, "little_flexor").joint("ring_mcp").qpos[0]
    assert with_coupling - without > 0.05


def test_conservative_variant_has_no_dissipation_and_conserves_energy(model_name):
    from pipeline.sim.models import conservative

    model = conservative(load(model_name))
    mj = model.mj
    assert model.name == f"{model_name}_conservative"
    assert not mj.dof_damping.any() and not mj.tendon_damping.any()
    assert not mj.dof_frictionloss.any() and not mj.tendon_frictionloss.any()  # dry friction dissipates too
    assert not mj.jnt_limited.any() and not mj.eq_active0.any()
    np.testing.assert_array_equal(mj.jnt_stiffness, load(model_name).mj.jnt_stiffness)  # springs stay
    again = mujoco.MjModel.from_xml_string(model.xml)  # its MJCF text is the variant
    assert not again.dof_damping.any()
    rng = np.random.default_rng(6)
    energy = _free_energy(mj, random_qpos(mj, rng, fraction=0.5), rng.normal(0, 1, mj.nv), seconds=10.0)
    assert np.abs(energy - energy[0]).max() / abs(energy[0]) < 1e-6
