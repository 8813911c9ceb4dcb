"""The residual on MuJoCo's own step (pipeline.kinds.residual): the untrained residual is its prior's MuJoCo
rollout bit for bit, training lowers the prior's error, and bad input is refused in one line, nothing written."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from helpers import joint_prior
from pipeline import load
from pipeline.kinds import REGISTRY
from pipeline.kinds.residual import ResidualPredictor
from pipeline.kinds.sysid import FittedPredictor
from pipeline.records.run import RUN_JSON
from pipeline.runs.kind import RolloutStart
from pipeline.sim import constraints, stepping
from pipeline.sim.models import from_xml
from pipeline.training import residual as training
from pipeline.training.residual import Correction, ResidualConfig

MODELS = Path(__file__).resolve().parents[2] / "models"
QUICK = dict(steps=24, windows=4, window_s=0.3, validate_every=4, rollout_threads=1, val_trajectories=2,
             val_horizon_s=1.0)


class _Frame:  # every joint's coordinates: what the two rollouts are compared in
    record_every = 10

    def in_coordinates(self, qpos, qvel):
        return qpos, qvel

    def momenta(self, q, v):
        return v


def test_the_untrained_residual_is_its_priors_mujoco_rollout_bit_for_bit():
    mj = from_xml(load("finger").xml)
    rng = np.random.default_rng(3)
    qpos, qvel = constraints.project(mj, constraints.reduction(mj), rng.uniform(-0.2, 0.6, (3, mj.nq)),
                                     rng.normal(0, 1, (3, mj.nv)))
    ctrl = rng.uniform(0, 10, (3, 41, mj.nu))
    start = RolloutStart(qpos=qpos, qvel=qvel, arrays={}, estimate=None, ctrl=ctrl)
    torch.manual_seed(0)
    correction = Correction(mj.nq, mj.nv, mj.ntendon, mj.nu, (16, 16), "tanh")
    residual = ResidualPredictor(stepping.MjRecords(mj, 10, threads=1), correction).rollout(start, 40, _Frame())
    prior = FittedPredictor(mj).rollout(start, 40, _Frame())
    assert np.array_equal(residual.q, prior.q) and np.array_equal(residual.p, prior.p)


def _train(cfg: ResidualConfig, data: Path, out: Path):
    kind = REGISTRY["residual"]
    return kind.train(cfg, data, out)


def test_the_residual_lowers_its_priors_error_and_records_its_run(joint_h5, tmp_path):
    prior = tmp_path / "off.xml"
    prior.write_text(joint_prior(stiffness=1.8, damping=0.6, armature=0.523))  # K 40 % and B 30 % off
    run = _train(ResidualConfig(prior=str(prior), **QUICK), joint_h5, tmp_path / "residual")
    recorded = json.loads((tmp_path / "residual" / RUN_JSON).read_text())
    assert recorded["train_config"]["prior"] == str(prior) and recorded["train_config"]["kind"] == "residual"
    # the best validated correction beats the prior it started from (validated at step 0, the prior itself)
    from pipeline.data.dataset import Dataset
    from pipeline.kinds.sysid import rollout as mujoco_rollout
    from pipeline.runs.validation import mujoco_val_rmse as val_rmse

    with Dataset(joint_h5) as ds:
        mj = from_xml(prior.read_text())
        alone = val_rmse(lambda q0, v0, u: mujoco_rollout(mj, q0, v0, u, 10)[0], ds, "exact", 2, 1.0, mj)
    assert run.best.epoch > 0 and run.best.val_rollout_rmse < 0.7 * alone
    model = REGISTRY["residual"].load(*_loaded(tmp_path / "residual"))
    assert isinstance(model, ResidualPredictor)


def _loaded(folder: Path):
    from pipeline.records.run import read_run
    from pipeline.runs.checkpoint import CHECKPOINT, read_checkpoint

    return read_checkpoint(folder / CHECKPOINT), read_run(folder)


def test_from_observations_the_window_starts_are_fitted_and_their_gap_recorded(noisy_joint, tmp_path):
    run = _train(ResidualConfig(observations="q", prior=str(MODELS / "joint.xml"), **QUICK), noisy_joint,
                 tmp_path / "q")
    gap = run.learner_config["continuity_rms"]
    assert gap is not None and 0 <= gap < 0.05
    assert run.dataset.coordinates == ("q_obs", "ctrl_obs")


def test_bad_input_is_refused_in_one_line_and_nothing_is_written(finger_h5, joint_h5, tmp_path, monkeypatch):
    cases = [(ResidualConfig(prior=str(MODELS / "joint.xml"), **QUICK), finger_h5, "the prior has 1 joints"),
             (ResidualConfig(prior=str(tmp_path), **QUICK), finger_h5, "a folder with no checkpoint"),
             (ResidualConfig(prior=str(tmp_path / "none.xml"), **QUICK), finger_h5, "no such MJCF file")]
    for k, (cfg, data, message) in enumerate(cases):
        with pytest.raises(ValueError, match=message) as err:
            _train(cfg, data, tmp_path / f"run{k}")
        assert "\n" not in str(err.value)
    real = training.stepping.MjRecords.jacobians

    def poisoned(self, *args):
        jx, jf = real(self, *args)
        return jx * np.nan, jf

    monkeypatch.setattr(training.stepping.MjRecords, "jacobians", poisoned)
    with pytest.raises(training.GradientError, match=r"at step 1: .* record \d+ of trajectory \d+ from record \d+"):
        _train(ResidualConfig(prior=str(MODELS / "joint.xml"), **QUICK), joint_h5, tmp_path / "nan")
    assert not any((tmp_path / name).exists() for name in ("run0", "run1", "run2", "nan"))


def test_bad_options_are_refused():
    for bad in ({"steps": 0}, {"window_s": 0.0}, {"continuity_weight": -1.0}, {"window_starts": "random"},
                {"observations": "qdot"}, {"lr": 0.0}):
        with pytest.raises(ValueError):
            ResidualConfig(**bad)
