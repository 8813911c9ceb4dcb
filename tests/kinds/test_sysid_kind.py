"""``sysid`` as a kind: a prior MJCF fitted to observed q (``pipeline.training.sysid``), written as a run folder
whose rollouts are MuJoCo's own, read by the runs folder as every kind's."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from helpers import JOINT_TRUTH, joint_prior
from pipeline import load
from pipeline.data.dataset import DatasetError
from pipeline.kinds import REGISTRY, open_runs
from pipeline.kinds import sysid as kind_module
from pipeline.kinds.sysid import rollout
from pipeline.records.run import read_run
from pipeline.runs.checkpoint import load_checkpoint
from pipeline.sim.models import from_xml
from pipeline.training.sysid import SysidConfig


def _train(cfg: SysidConfig, data, out):
    return REGISTRY["sysid"].train(cfg, data, out)


def test_the_kind_says_what_the_protocol_needs_to_know():
    sysid = REGISTRY["sysid"]
    assert (sysid.family, sysid.deterministic, sysid.tunable, sysid.takes_prior, sysid.fits_prior) == \
        ("mjcf", True, False, True, True)
    cfg = sysid.configure({"prior": "p.xml", "observations": "exact", "max_iters": 5})
    assert (cfg.prior, cfg.observations, cfg.max_iters) == ("p.xml", "exact", 5)
    with pytest.raises(ValueError, match=r"sysid takes no option\(s\) \['epochs'\]"):  # a torch learner's
        sysid.configure({"prior": "p.xml", "epochs": 3})
    with pytest.raises(ValueError, match=r"sysid takes no option\(s\) \['max_iter', 'seed'\]"):  # one it does not use
        sysid.check_options({"seed": 3, "max_iter": 5})
    assert SysidConfig(prior=Path("p.xml")).prior == "p.xml"  # a path recorded as its text
    assert REGISTRY.get("lstm") is None and "sysid" in REGISTRY
    with pytest.raises(ValueError, match="unknown learner 'lstm': expected one of nn, node"):
        REGISTRY["lstm"]


def test_the_sysid_learner_writes_a_run_folder_the_evaluation_reads(noisy_joint, tmp_path):
    """A prior 20 % off, fitted to the observed q alone: its checkpoint is the fitted MJCF (weights-only
    loadable), run.json has every parameter with its interval and flags, and the runs folder rolls it out
    with MuJoCo itself from the observed estimate, as every learner from observations starts."""
    prior = tmp_path / "prior.xml"
    truth = JOINT_TRUTH
    prior.write_text(joint_prior(1.2 * truth["stiffness"], 0.8 * truth["damping"], 1.15 * truth["armature"]))
    out = tmp_path / "runs" / "sysid"
    cfg = SysidConfig(trajectories=4, gains=False, rollout_threads=1, prior=str(prior), observations="q")
    run = _train(cfg, noisy_joint, out)
    assert run.fit.converged and run.stopped.startswith("converged")
    by_name = {p.name: p for p in run.fit.parameters}
    assert abs(by_name["hinge.stiffness"].value / JOINT_TRUTH["stiffness"] - 1) < 0.02
    assert by_name["hinge.damping"].interval > 0 and by_name["hinge.damping"].prior == 0.8 * JOINT_TRUTH["damping"]
    assert run.train_config["prior"] == str(prior) and run.observations == "q"
    assert run.history and run.best.val_rollout_rmse < 0.01
    assert read_run(out) == run  # run.json reads back as the record written
    payload = load_checkpoint(out / "checkpoint.pt")
    mj = from_xml(payload["xml"])
    assert abs(mj.jnt_stiffness[0] / JOINT_TRUTH["stiffness"] - 1) < 0.02
    with open_runs(tmp_path / "runs") as folder:
        assert folder.observed and list(folder.models) == ["sysid"]
        idx = np.arange(folder.ds.trajectories("test"))
        predicted = folder.rollout("test", idx, 50)["sysid"]
        start, t0 = folder._initial({"test": idx}, 50), folder.start_record
        every = int(folder.ds.attrs["record_every"])
        fitted = folder._fitted_start(lambda rows, k: rollout(mj, rows.qpos, rows.qvel, rows.ctrl, every)[0], start)
        q, _ = rollout(mj, fitted.qpos, fitted.qvel, fitted.ctrl[:, : t0 + 51], every)
        np.testing.assert_array_equal(predicted.q, q[:, t0:])  # MuJoCo's own rollout of the fitted MJCF
        floors = folder.floor_rollouts({"test": idx}, 50)["test"]
        exact = folder.read("test", idx)["q"][:, :51]
    sysid_error, floor_error, smoother_error = (np.sqrt(np.mean((x - exact) ** 2)) for x in (
        predicted.q, floors["mujoco_from_estimate"][0], floors["mujoco_from_smoother"][0]))
    assert sysid_error < 1.5 * floor_error  # as close to the truth as the truth itself from the estimate
    assert floor_error < smoother_error / 2  # the model's own start is worth more than the smoother's


def test_a_fit_that_stops_on_its_budget_says_so(noisy_joint, tmp_path):
    prior = tmp_path / "prior.xml"
    truth = JOINT_TRUTH
    prior.write_text(joint_prior(2 * truth["stiffness"], 0.5 * truth["damping"], 1.5 * truth["armature"]))
    run = _train(SysidConfig(trajectories=1, max_iters=1, gains=False, rollout_threads=1, prior=str(prior),
                             observations="q"), noisy_joint,
                 tmp_path / "run")
    assert not run.fit.converged and run.stopped.startswith("not converged")
    assert "maximum iterations" in run.fit.status


def test_the_sysid_learners_bad_input_is_refused_in_one_line(noisy_joint, joint_h5, tmp_path, monkeypatch):
    finger = tmp_path / "finger.xml"
    finger.write_text(load("finger").xml)
    with pytest.raises(ValueError, match=r"does not fit .*: the prior has 4 joints, the dataset's model 1") as err:
        _train(SysidConfig(prior=str(finger)), noisy_joint, tmp_path / "a")
    assert "\n" not in str(err.value)
    renamed = tmp_path / "renamed.xml"
    renamed.write_text(load("joint").xml.replace('"hinge"', '"knee"'))  # the joint and its actuator's target
    with pytest.raises(ValueError, match="the prior's joint 0 is 'knee', the dataset's model's 'hinge'"):
        _train(SysidConfig(prior=str(renamed)), noisy_joint, tmp_path / "b")
    with pytest.raises(DatasetError, match="pipeline data --noise"):
        _train(SysidConfig(observations="q"), joint_h5, tmp_path / "c")
    monkeypatch.setattr(kind_module, "available", lambda: False)
    with pytest.raises(ValueError, match=r"pip install -e '\.\[sysid\]'"):
        _train(SysidConfig(), noisy_joint, tmp_path / "d")
    assert not any((tmp_path / k).exists() for k in "abcd")


def test_the_sysid_learner_reads_the_observations_alone(noisy_joint, tmp_path):
    """Every array but q_obs and ctrl_obs overwritten in a copy: the same fit, to the bit."""
    from helpers import corrupted_copy

    corrupted = corrupted_copy(noisy_joint, tmp_path / "corrupted.h5")
    cfg = SysidConfig(trajectories=1, max_iters=2, gains=False, rollout_threads=1, observations="q")
    xml = []
    for data in (noisy_joint, corrupted):
        _train(cfg, data, tmp_path / data.stem)
        xml.append(load_checkpoint(tmp_path / data.stem / "checkpoint.pt")["xml"])
    assert xml[0] == xml[1]
