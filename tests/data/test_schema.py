"""Schema 2: units and names on every array, initial states that replay bit for bit, v1 files upgraded."""

from __future__ import annotations

import json

import h5py
import mujoco
import numpy as np
import pytest
from mujoco import rollout

from pipeline import load
from pipeline.cli.main import main
from pipeline.data.dataset import PER_TRAJECTORY, SCHEMA_VERSION, Dataset, DatasetError
from pipeline.data.generate import generate_file, upgrade
from pipeline.data.schema import control_units, describe
from pipeline.sim.models import Model
from pipeline.sim.plan import DataConfig

DEFAULT_MODELS = ("joint", "finger", "hand")

# A slide joint driven by a position servo and a hinge by a motor: the units must follow the joint
# and actuator types, not the project's models.
SLIDE_XML = """
<mujoco model="slider">
  <option timestep="0.002" integrator="RK4"/>
  <worldbody>
    <body name="cart">
      <joint name="rail" type="slide" axis="1 0 0" stiffness="20" damping="1"/>
      <geom type="box" size="0.1 0.05 0.05" mass="1"/>
      <body name="pole">
        <joint name="pivot" type="hinge" axis="0 1 0" stiffness="2" damping="0.1"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.3" size="0.02" mass="0.2"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="servo" joint="rail" kp="30" ctrlrange="-0.2 0.2"/>
    <motor name="torque" joint="pivot" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
"""


@pytest.fixture(scope="module", params=DEFAULT_MODELS)
def made(request, tmp_path_factory) -> tuple[Model, Dataset]:
    model = load(request.param)
    path = tmp_path_factory.mktemp("schema") / f"{request.param}.h5"
    generate_file(path, model, DataConfig(trajectories=8, seconds=1.0, seed=3))
    return model, Dataset(path)


def test_rollout_from_the_stored_model_state_and_controls_reproduces_q_bit_for_bit(made):
    """What the file says is enough to redo it: model_xml, initial_state, ctrl held record_every steps."""
    _, ds = made
    mj = mujoco.MjModel.from_xml_string(ds.model_xml)
    every = int(ds.attrs["record_every"])
    layout = json.loads(ds.describe("initial_state")["layout"])
    assert ds.describe("initial_state")["state_spec"] == int(mujoco.mjtState.mjSTATE_FULLPHYSICS)
    qpos = slice(*layout["qpos"])
    for split in ds.splits:
        stored = ds.read(split, ["q", "ctrl"])
        state0 = ds.initial_state(split)
        assert state0.shape == (ds.trajectories(split), mujoco.mj_stateSize(mj, mujoco.mjtState.mjSTATE_FULLPHYSICS))
        controls = np.repeat(stored["ctrl"][:, :-1], every, axis=1)
        states, _ = rollout.rollout(mj, mujoco.MjData(mj), state0, controls)
        q = np.concatenate([state0[:, None, qpos], states[:, every - 1 :: every, qpos]], axis=1)
        assert np.array_equal(q, stored["q"]), split


def test_the_stored_model_text_compiles_to_the_simulated_model(made):
    """The six-digit numbers to_xml writes are what is simulated, not the spec's unrounded ones."""
    model, _ = made
    again = mujoco.MjModel.from_xml_string(model.xml)
    for name in ("tendon_lengthspring", "body_mass", "body_inertia", "geom_size", "jnt_stiffness", "dof_armature"):
        assert np.array_equal(getattr(model.mj, name), getattr(again, name)), name


def test_every_per_sample_array_has_units_and_names(made):
    model, ds = made
    mj = model.mj
    joints = [mujoco.mj_id2name(mj, mujoco.mjtObj.mjOBJ_JOINT, int(mj.dof_jntid[d])) for d in range(mj.nv)]
    expected = {"q": "rad", "qdot": "rad/s", "qacc": "rad/s^2", "p": "N m s", "pdot": "N m", "qfrc_passive": "N m",
                "qfrc_actuator": "N m", "qfrc_bias": "N m", "qfrc_constraint": "N m"}
    with h5py.File(ds.path) as f:
        for split in ds.splits:
            g = f[split]
            assert g["time"].attrs["units"] == "s"
            for key in g:
                if key in PER_TRAJECTORY:
                    continue
                attrs = g[key].attrs
                assert "units" in attrs, (split, key)
                if key.startswith("energy"):
                    assert attrs["units"] == "J" and "names" not in attrs
                    continue
                names, units = list(attrs["names"]), list(attrs["units"])
                assert len(names) == len(units) == g[key].shape[-1], key
                if key == "ctrl":
                    assert names == list(ds.attrs["actuator_names"])
                    assert units == (["N m"] if model.name == "joint" else ["N"] * mj.nu)  # joint motor / tendons
                elif key.endswith("_ind"):
                    assert names == list(ds.attrs["independent_joints"])
                    assert set(units) == {expected[key.removesuffix("_ind")]}
                else:
                    assert names == joints and set(units) == {expected[key]}, key


def test_units_follow_joint_and_actuator_types():
    mj = mujoco.MjModel.from_xml_string(SLIDE_XML)
    assert describe(mj, "q") == {"units": ["m", "rad"], "names": ["rail", "pivot"]}
    assert describe(mj, "p")["units"] == ["N s", "N m s"]
    assert describe(mj, "qfrc_actuator")["units"] == ["N", "N m"]
    assert describe(mj, "qacc")["units"] == ["m/s^2", "rad/s^2"]
    assert control_units(mj) == ["m", "N m"]  # a position servo's target, a motor's torque
    with pytest.raises(KeyError, match="no units known"):
        describe(mj, "mystery")


def _as_version_1(path, out):
    """The same file as schema 1 wrote it: no units, names or initial states."""
    with h5py.File(path) as src, h5py.File(out, "w") as f:
        for name in src:
            src.copy(src[name], f, name=name)
        f.attrs.update(dict(src.attrs))
        f.attrs["schema_version"] = 1
        for split in f:
            if isinstance(f[split], h5py.Group):
                del f[split]["initial_state"]
                for key in f[split]:
                    for attr in ("units", "names"):
                        if attr in f[split][key].attrs:
                            del f[split][key].attrs[attr]
    return out


def test_version_1_is_refused_naming_the_upgrade_and_the_upgrade_keeps_every_value(tmp_path, finger_h5, capsys):
    old = _as_version_1(finger_h5, tmp_path / "old.h5")
    with pytest.raises(DatasetError, match=rf"schema_version 1, this reader reads {SCHEMA_VERSION}: upgrade it with "
                                           rf"python -m pipeline upgrade --data {old}"):
        Dataset(old)
    assert main(["upgrade", "--data", str(old)]) == 0  # in place
    assert "schema version 1 -> 2" in capsys.readouterr().out
    new, ref = Dataset(old), Dataset(finger_h5)
    assert new.attrs["upgraded_from"] == 1
    for split in ref.splits:
        a, b = new.read(split), ref.read(split)
        assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a), split
        assert np.array_equal(new.initial_state(split), ref.initial_state(split)), split
        for key in a:
            assert new.describe(key) == ref.describe(key), key
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.h5"]  # no temporaries left


def test_upgrade_refuses_what_it_cannot_upgrade_and_writes_nothing(tmp_path, finger_h5, capsys):
    assert main(["upgrade", "--data", str(finger_h5), "--out", str(tmp_path / "new.h5")]) == 1
    assert f"{finger_h5} has schema_version {SCHEMA_VERSION}: only versions [1]" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
    old = _as_version_1(finger_h5, tmp_path / "old.h5")
    before = old.read_bytes()
    assert main(["upgrade", "--data", str(old), "--out", str(old.with_name("taken.h5"))]) == 0
    assert main(["upgrade", "--data", str(old), "--out", str(old.with_name("taken.h5"))]) == 1
    assert "exists" in capsys.readouterr().err
    assert old.read_bytes() == before  # --out leaves the source alone
    with pytest.raises(DatasetError, match="dataset not found"):
        upgrade(tmp_path / "missing.h5")
