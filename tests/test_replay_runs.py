"""The replay stage end to end: trained runs of a folder rolled out and recorded beside the truth."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from rerun.chunk import RrdReader

from pipeline import dataset, load
from pipeline.cli import main
from pipeline.evaluate import Mechanics
from pipeline.replay import body_names, replay_runs
from pipeline.simulate import DataConfig
from pipeline.train import TrainConfig, train

FAST = dict(epochs=2, steps_per_epoch=5, batch_size=128, rollout_steps=0, val_trajectories=2, val_horizon_s=0.2,
            hidden=(16, 16))


@pytest.fixture(scope="module")
def finger_runs(tmp_path_factory):
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("replay")
    data = dataset.generate_file(root / "finger.h5", load("finger"), DataConfig(trajectories=8, seconds=1.0, seed=4))
    runs = root / "runs" / "finger"
    train(TrainConfig(kind="nn", **FAST), data, runs / "nn")
    train(TrainConfig(kind="structured", physical=True, **FAST), data, runs / "structured_physical")
    return data, runs


def test_reduced_states_map_back_to_mujoco_qpos_and_qvel(finger_runs):
    data, _ = finger_runs
    ds = dataset.Dataset(data)
    a = ds.read("test", ["q", "qdot", "q_ind", "p_ind"], trajectories=slice(0, 1))
    mj = load("finger").mj
    qpos, qvel = Mechanics(mj, reduced=True).full_state(a["q_ind"][0], a["p_ind"][0])
    np.testing.assert_allclose(qpos, a["q"][0], atol=1e-3)  # the soft equality's residual
    np.testing.assert_allclose(qvel, a["qdot"][0], atol=2e-2 * np.abs(a["qdot"]).max())


def test_replay_runs_records_every_model_and_the_truth(finger_runs, tmp_path):
    _, runs = finger_runs
    out = replay_runs(runs, 0, tmp_path / "finger.rrd", split="val", horizon_s=0.5)
    entities = {str(c.entity_path) for c in RrdReader(out).stream()}
    mj = load("finger").mj
    for root in ("/truth", "/nn", "/structured_physical"):
        for body in body_names(mj):
            assert f"{root}/bodies/{body}" in entities


def test_replay_cli_and_its_errors(finger_runs, tmp_path, capsys):
    _, runs = finger_runs
    out = tmp_path / "r.rrd"
    assert main(["replay", "--runs", str(runs), "--trajectory", "0", "--out", str(out), "--models", "nn",
                 "--split", "test_ood", "--horizon", "0.3"]) == 0
    assert out.is_file() and "rerun" in capsys.readouterr().out
    assert main(["replay", "--runs", str(runs), "--trajectory", "99", "--out", str(out)]) == 2
    assert "trajectory must be in [0," in capsys.readouterr().err
    assert main(["replay", "--runs", str(runs), "--models", "lstm", "--out", str(out)]) == 2
    assert "unknown model folder(s) ['lstm']" in capsys.readouterr().err
    assert main(["replay", "--runs", str(tmp_path / "none"), "--out", str(out)]) == 2
    assert "runs folder not found" in capsys.readouterr().err
