"""Every model compiles, steps cleanly, is fully named and deterministic; loading errors are clear."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from helpers import random_ctrl
from pipeline import ModelError, load, model_names
from pipeline.sim import models as models_module
from pipeline.sim.models import actuator_names, from_xml, joint_names, movable_joints, tendon_names, with_energy


def test_the_projects_models_are_listed_defaults_first():
    assert model_names() == ["joint", "finger", "hand", "finger_plant", "mass_spring"]


def test_model_names_lists_every_file_of_the_models_folder(tmp_path, monkeypatch):
    for stem in ("hand", "zeta", "joint", "alpha"):
        (tmp_path / f"{stem}.xml").write_text("<mujoco/>")
    (tmp_path / "notes.txt").write_text("not a model")
    monkeypatch.setattr(models_module, "MODELS_DIR", tmp_path)
    assert model_names() == ["joint", "hand", "alpha", "zeta"]  # defaults in their order, then the rest sorted


def test_energy_flag_is_set_in_one_place_without_touching_the_callers_model():
    bare = mujoco.MjModel.from_xml_string('<mujoco><worldbody><body><joint/><geom size="0.1"/></body></worldbody>'
                                          "</mujoco>")
    energy = int(mujoco.mjtEnableBit.mjENBL_ENERGY)
    enabled = with_energy(bare)
    assert enabled.opt.enableflags & energy and not bare.opt.enableflags & energy
    assert with_energy(enabled) is enabled
    rk4 = from_xml(load("joint").xml, integrator=mujoco.mjtIntegrator.mjINT_IMPLICITFAST)
    assert rk4.opt.enableflags & energy and rk4.opt.integrator == int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST)


def test_an_outside_models_stored_mjcf_is_the_model_as_simulated_energies_on(tmp_path):
    path = tmp_path / "bare.xml"
    path.write_text('<mujoco><worldbody><body><joint name="h" stiffness="2"/><geom size="0.1" mass="1"/></body>'
                    "</worldbody></mujoco>")
    model = load(path)
    stored = mujoco.MjModel.from_xml_string(model.xml)  # what a reader of the dataset's model_xml compiles
    assert stored.opt.enableflags & int(mujoco.mjtEnableBit.mjENBL_ENERGY)
    data = mujoco.MjData(stored)
    data.qpos[0] = 0.5
    mujoco.mj_forward(stored, data)
    assert data.energy[0] == pytest.approx(0.5 * 2 * 0.5**2)  # the spring's potential, not 0


def test_movable_joints_are_hinges_and_slides():
    mixed = mujoco.MjModel.from_xml_string("""
<mujoco><worldbody>
  <body><joint name="a" type="hinge"/><geom size="0.1"/>
    <body><joint name="b" type="ball"/><geom size="0.1"/>
      <body><joint name="c" type="slide"/><geom size="0.1"/></body></body></body>
</worldbody></mujoco>""")
    assert movable_joints(mixed).tolist() == [0, 2]
    assert movable_joints(load("hand").mj).tolist() == list(range(20))


def test_loads_by_name_and_by_path(model_name):
    by_name = load(model_name)
    by_path = load(by_name.path)
    assert by_name.sha256 == by_path.sha256
    assert len(by_name.sha256) == 64
    # The stored MJCF text compiles back to the same model.
    again = mujoco.MjModel.from_xml_string(by_name.xml)
    sizes = lambda m: (m.nq, m.nv, m.nu, m.ntendon, m.neq)  # noqa: E731
    assert sizes(again) == sizes(by_name.mj)
    for field in ("jnt_stiffness", "dof_damping", "dof_armature", "body_pos", "body_quat", "body_mass",
                  "body_inertia", "site_pos", "tendon_stiffness", "tendon_damping", "eq_data"):
        np.testing.assert_allclose(getattr(again, field), getattr(by_name.mj, field), rtol=1e-12, atol=1e-15,
                                   err_msg=field)


def test_energy_flag_enabled_in_mjcf(model_name):
    spec = mujoco.MjSpec.from_file(str(load(model_name).path))
    assert spec.option.enableflags & mujoco.mjtEnableBit.mjENBL_ENERGY


def test_everything_is_named(model_name):
    mj = load(model_name).mj
    for kind, got in (("joint", joint_names(mj)), ("tendon", tendon_names(mj)), ("actuator", actuator_names(mj))):
        assert all(got), f"unnamed {kind} in {model_name}: {got}"
        assert len(set(got)) == len(got), f"duplicate {kind} names in {model_name}"


def _run(mj: mujoco.MjModel, seed: int, seconds: float = 1.0) -> tuple[np.ndarray, mujoco.MjData]:
    rng = np.random.default_rng(seed)
    data = mujoco.MjData(mj)
    steps = round(seconds / mj.opt.timestep)
    hold = 50  # new random control every 50 steps
    out = np.empty((steps, mj.nq))
    for t in range(steps):
        if t % hold == 0:
            data.ctrl[:] = random_ctrl(mj, rng)
        mujoco.mj_step(mj, data)
        out[t] = data.qpos
    return out, data


def test_steps_one_second_without_warnings(model_name):
    mj = load(model_name).mj
    traj, data = _run(mj, seed=0)
    assert np.all(np.isfinite(traj))
    warnings = {mujoco.mjtWarning(i).name: int(w.number) for i, w in enumerate(data.warning) if w.number}
    assert not warnings, f"MuJoCo warnings in {model_name}: {warnings}"
    assert np.ptp(traj, axis=0).max() > 1e-2, "random controls should move the model"


def test_deterministic_under_seed(model_name):
    mj = load(model_name).mj
    a, _ = _run(mj, seed=3, seconds=0.3)
    b, _ = _run(mj, seed=3, seconds=0.3)
    c, _ = _run(mj, seed=4, seconds=0.3)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_missing_path_is_one_line_error(tmp_path):
    path = tmp_path / "absent.xml"
    with pytest.raises(ModelError, match="absent.xml") as err:
        load(path)
    assert "\n" not in str(err.value)


def test_malformed_xml_is_one_line_error(tmp_path):
    path = tmp_path / "broken.xml"
    path.write_text("<mujoco><worldbody><body></mujoco>")
    with pytest.raises(ModelError, match="broken.xml") as err:
        load(path)
    assert "\n" not in str(err.value)


def test_model_that_fails_to_compile_is_one_line_error(tmp_path):
    path = tmp_path / "badjoint.xml"
    path.write_text('<mujoco><worldbody><body><joint type="elbow"/><geom size="1"/></body></worldbody></mujoco>')
    with pytest.raises(ModelError, match="badjoint.xml") as err:
        load(path)
    assert "\n" not in str(err.value)


def test_unknown_name_lists_the_known_ones():
    with pytest.raises(ModelError, match="unknown model 'thumb'.*finger"):
        load("thumb")


def test_model_without_joints_is_rejected(tmp_path):
    path = tmp_path / "rigid.xml"
    path.write_text('<mujoco><worldbody><geom size="1"/></worldbody></mujoco>')
    with pytest.raises(ModelError, match="no joints"):
        load(path)


def test_foreign_model_loads_and_gets_energy(tmp_path):
    path = tmp_path / "pendulum.xml"
    path.write_text(
        '<mujoco><worldbody><body pos="0 0 1"><joint name="swing" axis="0 1 0"/>'
        '<geom type="capsule" fromto="0 0 0 0 0 -0.5" size="0.05"/></body></worldbody></mujoco>'
    )
    model = load(path)
    assert model.name == "pendulum"
    assert model.mj.opt.enableflags & mujoco.mjtEnableBit.mjENBL_ENERGY


def test_cli_error_is_one_line(capsys, tmp_path):
    from pipeline.cli.main import main

    assert main(["models", str(tmp_path / "nothing.xml")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "nothing.xml" in err
