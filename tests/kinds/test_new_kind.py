"""A kind added as docs/development.md says, one file (``hold.py`` beside this test) and one registry entry, runs
through the command line's train, evaluate and replay with no other file edited; and a run compiles its prior once."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from helpers import JOINT_TRUTH, joint_prior
from hold import Hold
from pipeline.cli.main import main
from pipeline.data.dataset import Dataset
from pipeline.kinds import REGISTRY
from pipeline.records import results
from pipeline.records.run import read_run


def test_a_kind_in_one_file_trains_evaluates_and_replays_through_the_command_line(joint_h5, tmp_path, capsys):
    runs = tmp_path / "runs"
    with REGISTRY.including(Hold()):
        assert main(["train", "--learner", "hold", "--data", str(joint_h5), "--out", str(runs / "hold"),
                     "--quiet"]) == 0
        assert main(["train", "--learner", "hold", "--data", str(joint_h5), "--out", str(runs / "x"), "--seed",
                     "1"]) == 2  # a shared option it does not take is refused
        assert "--seed is taken by" in capsys.readouterr().err
        assert main(["evaluate", "--runs", str(runs), "--horizons", "1", "--no-figures"]) == 0
        assert main(["replay", "--runs", str(runs), "--out", str(tmp_path / "hold.rrd"), "--horizon", "0.5"]) == 0
    assert "hold" not in REGISTRY  # the registry as it was
    run = read_run(runs / "hold")
    assert run.kind == "hold" and run.key and run.best.val_rollout_rmse > 0
    evaluated = results.load(runs / "results.json")
    split = evaluated.splits["test"]
    with Dataset(joint_h5) as ds:
        steps = round(1.0 / ds.dt)
        q = ds.read("test", ["q"], trajectories=np.array(split.indices))["q"][:, : steps + 1]
    # its rollout is its start held: the RMSE over each trajectory's first second of the recorded q from q0
    expected = np.median(np.sqrt(np.mean((q[:, 1:] - q[:, :1]) ** 2, axis=(1, 2))))
    assert split.models["hold"].horizons["1s"].q_rmse.median == pytest.approx(expected, rel=1e-12)
    assert (tmp_path / "hold.rrd").stat().st_size > 0


def test_a_kind_in_one_file_is_benchmarked_beside_the_others(joint_h5, tmp_path):
    from pipeline.benchmarks.benchmark import run_dataset
    from pipeline.benchmarks.protocol import Protocol

    with REGISTRY.including(Hold()):
        protocol = Protocol(learners=("nn", "hold"), seeds=2, lr_factors=(1.0,), rollout_steps=0, search_epochs=1,
                            epochs=1, steps_per_epoch=3, patience=1, horizons_s=(0.5,), workers=1,
                            evaluate_kwargs=(("max_trajectories", 2),), judged_on=())
        record = run_dataset(joint_h5, tmp_path / "joint", protocol)
    hold = record.models["hold"]
    assert hold.family == "baseline" and hold.setting == "default" and not hold.search  # nothing to search
    spread = hold.q_rmse["test"]["0.5s"]
    assert spread.min == spread.max == spread.median > 0  # one deterministic run in both seed folders
    assert read_run(tmp_path / "joint" / "seed1" / "hold").key == read_run(tmp_path / "joint" / "seed0" / "hold").key


def test_a_run_compiles_its_prior_once(noisy_joint, tmp_path, monkeypatch):
    """The prior's text is read, checked and compiled once (``runs.prior.Prior``), and that one model is what the
    fit and its validation use."""
    prior_xml = joint_prior(1.2 * JOINT_TRUTH["stiffness"], 0.8 * JOINT_TRUTH["damping"], JOINT_TRUTH["armature"])
    (tmp_path / "prior.xml").write_text(prior_xml)
    compiled = []
    real = mujoco.MjModel.from_xml_string

    def counting(xml, *args, **kwargs):
        compiled.append(xml)
        return real(xml, *args, **kwargs)

    monkeypatch.setattr(mujoco.MjModel, "from_xml_string", counting)
    budgets = {"sysid": {"trajectories": 2, "max_iters": 2},
               "residual": {"steps": 2, "windows": 2, "window_s": 0.2, "validate_every": 1, "train_trajectories": 2}}
    for name, budget in budgets.items():
        compiled.clear()
        kind = REGISTRY[name]
        cfg = kind.configure({"prior": str(tmp_path / "prior.xml"), "observations": "q", "val_trajectories": 2,
                              "rollout_threads": 1, **budget})
        run = kind.train(cfg, noisy_joint, tmp_path / name)
        assert run.prior.sha256 and compiled.count(prior_xml) == 1, name


def test_the_prior_is_recorded_whichever_way_it_was_chosen_and_refused_where_unused(noisy_joint, tmp_path, capsys):
    import hashlib

    kind = REGISTRY["sysid"]
    run = kind.train(kind.configure({"observations": "q", "trajectories": 1, "max_iters": 1, "rollout_threads": 1}),
                     noisy_joint, tmp_path / "sysid")
    with Dataset(noisy_joint) as ds:
        own = hashlib.sha256(ds.model_xml.encode()).hexdigest()
    assert (run.prior.path, run.prior.source, run.prior.sha256) == (None, "dataset", own)  # the dataset's own model
    assert read_run(tmp_path / "sysid").prior == run.prior
    assert main(["train", "--learner", "nn", "--data", str(noisy_joint), "--out", str(tmp_path / "nn"), "--prior",
                 str(tmp_path / "sysid")]) == 2
    err = capsys.readouterr().err
    assert "--prior is taken by sysid, residual, not by nn" in err and err.count("\n") == 1
    assert not (tmp_path / "nn").exists()  # refused before anything is written
