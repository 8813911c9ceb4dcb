"""Observations (pipeline.data.sensors): noisy, quantised encoder angles and observed controls, beside the truth."""

from __future__ import annotations

import h5py
import mujoco
import numpy as np
import pytest

from pipeline import load
from pipeline.data.check import check_file
from pipeline.data.dataset import Dataset
from pipeline.data.generate import generate_file
from pipeline.data.sensors import observe, quantise
from pipeline.sim.plan import DataConfig

SMALL = dict(trajectories=8, seconds=0.5, seed=3, threads=1)


@pytest.fixture(scope="module")
def noisy_finger(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sensors")
    exact = generate_file(tmp / "exact.h5", load("finger"), DataConfig(**SMALL))
    noisy = generate_file(tmp / "noisy.h5", load("finger"),
                          DataConfig(**SMALL, noise=(("q", 1e-3), ("ctrl", 0.5)), encoder_resolution=1.5e-3))
    return exact, noisy


def test_observations_are_stored_beside_exact_arrays_that_stay_the_same(noisy_finger):
    exact, noisy = noisy_finger
    with Dataset(exact) as a, Dataset(noisy) as b:
        for split in a.splits:
            assert not {"q_obs", "ctrl_obs", "q_obs_ind"} & set(a.arrays_in[split])
            assert {"q_obs", "ctrl_obs", "q_obs_ind"} <= set(b.arrays_in[split])
            for key in a.arrays_in[split]:
                np.testing.assert_array_equal(a.read(split, [key])[key], b.read(split, [key])[key])
    assert "ok." in check_file(noisy).summary()


def test_observation_attributes_state_units_names_and_the_noise_model(noisy_finger):
    with Dataset(noisy_finger[1]) as ds:
        q, obs = ds.describe_in("train", "q"), ds.describe_in("train", "q_obs")
        assert obs["units"] == q["units"] and obs["names"] == q["names"]
        assert obs["noise_sigma"] == 1e-3 and obs["resolution"] == 1.5e-3 and obs["observation_of"] == "q"
        assert ds.describe_in("train", "q_obs_ind")["names"] == ds.describe_in("train", "q_ind")["names"]
        ctrl = ds.describe_in("train", "ctrl_obs")
        assert ctrl["units"] == ds.describe_in("train", "ctrl")["units"] == ["N"] * 4
        assert ctrl["noise_sigma"] == 0.5 and ctrl["resolution"] == 0.0


def test_observed_angles_are_encoder_steps_and_the_independent_columns_are_the_same_readings(noisy_finger):
    with Dataset(noisy_finger[1]) as ds:
        a = ds.read("train", ["q", "q_obs", "q_obs_ind"])
    steps = a["q_obs"] / 1.5e-3
    np.testing.assert_allclose(steps, np.round(steps), rtol=0, atol=1e-9)
    mj = load("finger").mj
    columns = mj.jnt_qposadr[[mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_JOINT, j) for j in ("mcp_abd", "mcp", "pip")]]
    np.testing.assert_array_equal(a["q_obs_ind"], a["q_obs"][..., columns])  # dip follows pip: not independent
    assert 0 < np.abs(a["q_obs"] - a["q"]).mean() < 5e-3


def test_noise_has_its_stated_spread_and_quantisation_its_half_step():
    rng = np.random.default_rng(0)
    arrays = {"q": rng.uniform(-1, 1, (4, 5000, 3)), "ctrl": rng.uniform(0, 10, (4, 5000, 2))}
    cfg = DataConfig(noise=(("q", 2e-3), ("ctrl", 0.3)))
    out = observe(cfg, "train", 0, arrays)
    assert abs((out["q_obs"] - arrays["q"]).std() / 2e-3 - 1) < 0.02
    assert abs((out["ctrl_obs"] - arrays["ctrl"]).std() / 0.3 - 1) < 0.02
    assert abs((out["q_obs"] - arrays["q"]).mean()) < 1e-4
    only_steps = observe(DataConfig(encoder_resolution=0.01), "train", 0, arrays)
    error = only_steps["q_obs"] - arrays["q"]
    assert np.abs(error).max() <= 0.005 + 1e-12 and abs(error.std() - 0.01 / np.sqrt(12)) < 1e-4  # uniform
    np.testing.assert_array_equal(only_steps["ctrl_obs"], arrays["ctrl"])  # no ctrl noise asked for
    np.testing.assert_array_equal(quantise(arrays["q"], 0.0), arrays["q"])


def test_noise_is_the_same_however_the_trajectories_are_chunked_and_differs_by_seed():
    rng = np.random.default_rng(1)
    arrays = {"q": rng.uniform(-1, 1, (6, 50, 2)), "ctrl": rng.uniform(0, 1, (6, 50, 1))}
    cfg = DataConfig(noise=(("q", 1e-3),), seed=5)
    whole = observe(cfg, "val", 0, arrays)
    parts = [observe(cfg, "val", lo, {k: v[lo:lo + 2] for k, v in arrays.items()}) for lo in (0, 2, 4)]
    np.testing.assert_array_equal(np.concatenate([p["q_obs"] for p in parts]), whole["q_obs"])
    other_seed = observe(DataConfig(noise=(("q", 1e-3),), seed=6), "val", 0, arrays)
    other_split = observe(cfg, "test", 0, arrays)
    assert not np.array_equal(other_seed["q_obs"], whole["q_obs"])
    assert not np.array_equal(other_split["q_obs"], whole["q_obs"])


@pytest.mark.parametrize("fields, message", [
    (dict(noise=(("qdot", 1e-3),)), "noise takes q=SIGMA and ctrl=SIGMA"),
    (dict(noise=(("q", 1e-3), ("q", 2e-3))), "each at most once"),
    (dict(noise=(("q", -1e-3),)), "must be finite and >= 0"),
    (dict(noise=(("q", float("inf")),)), "must be finite and >= 0"),
    (dict(encoder_resolution=-1.0), "encoder_resolution must be finite and >= 0"),
    (dict(encoder_resolution=float("inf")), "encoder_resolution must be finite"),
])
def test_bad_sensor_options_are_refused_in_one_line(fields, message):
    with pytest.raises(ValueError, match=message) as err:
        DataConfig(**fields)
    assert "\n" not in str(err.value)


def test_a_file_whose_config_promises_observations_without_them_fails_its_check(noisy_finger, tmp_path):
    broken = tmp_path / "broken.h5"
    broken.write_bytes(noisy_finger[1].read_bytes())
    with h5py.File(broken, "a") as f:
        del f["val/q_obs"]
    with pytest.raises(ValueError, match=r"lacks the arrays \['q_obs'\]"):
        check_file(broken)


def test_the_data_command_takes_noise_and_resolution(tmp_path):
    from pipeline.cli.main import main

    out = tmp_path / "d.h5"
    assert main(["data", "--model", "joint", "--out", str(out), "--trajectories", "5", "--seconds", "0.3",
                 "--noise", "q=0.002", "--encoder-resolution", "0.001", "--quiet", "--rollout-threads", "1"]) == 0
    with Dataset(out) as ds:
        assert ds.config.noise == (("q", 0.002),) and ds.config.encoder_resolution == 0.001
        assert "q_obs_ind" not in ds.arrays_in["train"]  # no equality: q_obs is already independent
        assert ds.describe_in("train", "q_obs")["noise_sigma"] == 0.002
