"""Training from what a real finger gives (``--observations q``): the observed angles and controls only."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from helpers import corrupted_copy
from pipeline import learners
from pipeline.data import sensors
from pipeline.data.dataset import Dataset, DatasetError
from pipeline.runs import estimate
from pipeline.runs.checkpoint import load_checkpoint
from pipeline.training.train import TrainConfig, config, train

QUICK = dict(epochs=2, steps_per_epoch=6, rollout_steps=4, rollout_batch=8, val_trajectories=2, val_horizon_s=0.2,
             hidden=(16, 16), observations="q")


NOMINAL = str(Path(__file__).resolve().parents[2] / "models" / "finger.xml")


@pytest.mark.parametrize("kind", list(learners.LEARNERS))
def test_every_learner_trains_on_the_observations_alone(kind, observed_finger, tmp_path):
    corrupted = corrupted_copy(observed_finger, tmp_path / "corrupted.h5")
    weights = []
    for data in (observed_finger, corrupted):
        out = tmp_path / data.stem
        run = train(config(kind, **QUICK, lr=1e-3), data, out)
        assert run.observations == "q"
        assert run.dataset.coordinates == ("q_obs_ind", "ctrl_obs")
        weights.append(load_checkpoint(out / "checkpoint.pt")["weights"])
    assert weights[0].keys() == weights[1].keys()
    for name in weights[0]:
        assert torch.equal(weights[0][name], weights[1][name]), name


def test_the_exact_protocol_reads_what_the_corruption_changed(observed_finger, tmp_path):
    """The control of the test above: trained on exact labels, the corrupted copy gives other weights."""
    corrupted = corrupted_copy(observed_finger, tmp_path / "corrupted.h5")
    settings = {**QUICK, "observations": "exact"}
    runs = []
    for data in (observed_finger, corrupted):
        train(config("accel", **settings), data, tmp_path / data.stem)
        runs.append(load_checkpoint(tmp_path / data.stem / "checkpoint.pt")["weights"])
    assert any(not torch.equal(runs[0][k], runs[1][k]) for k in runs[0])


def test_hamiltonian_models_learn_their_own_momentum_from_a_velocity(observed_finger, tmp_path):
    """hnn and phnn carry a learned map p = P q'; structured and physical use their own M(q): p = M q'."""
    out = tmp_path / "structured"
    train(config("structured", **QUICK, lr=1e-3), observed_finger, out)
    from pipeline.kinds.learned import load_learner

    model = load_learner(out)
    q = torch.zeros(3, model.n) + 0.1
    qd = torch.randn(3, model.n)
    x = model.state_from_velocity(q, qd)
    torch.testing.assert_close(model.vector_field(x, torch.zeros(3, model.m))[..., : model.n], qd)
    hnn = load_learner(_trained(observed_finger, tmp_path, "hnn"))
    assert hnn.momentum_map is not None and hnn.momentum_map.shape == (hnn.n, hnn.n)
    x = hnn.state_from_velocity(q, qd)
    assert x.shape == (3, 2 * hnn.n) and torch.isfinite(x).all()


def _trained(data, tmp_path, kind):
    out = tmp_path / kind
    train(config(kind, **QUICK, lr=1e-3), data, out)
    return out


def test_an_hnn_trained_on_momenta_has_no_map_from_velocities(finger_h5, tmp_path, fast):
    from pipeline.kinds.learned import load_learner

    out = tmp_path / "hnn"
    train(config("hnn", **fast), finger_h5, out)
    model = load_learner(out)
    with pytest.raises(ValueError, match="--observations q"):
        model.state_from_velocity(torch.zeros(1, model.n), torch.zeros(1, model.n))


def test_bad_input_is_refused_in_one_line(finger_h5, tmp_path):
    with pytest.raises(DatasetError, match=r"no observations \(q_obs_ind\).*pipeline data --noise q=SIGMA"):
        train(config("accel", **QUICK), finger_h5, tmp_path / "run")
    with pytest.raises(ValueError, match="--rollout-steps must be >= 1"):
        TrainConfig(kind="accel", observations="q", rollout_steps=0)
    with pytest.raises(ValueError, match="unknown observations"):
        TrainConfig(kind="accel", observations="qdot", rollout_steps=4)


def test_from_observations_the_multi_step_setting_defaults_to_the_recommended_one_and_says_so():
    cfg = TrainConfig(kind="accel", observations="q")
    assert (cfg.rollout_steps, cfg.rollout_start, cfg.window_starts) == (32, 8, "free")
    assert "--rollout-steps 32 --rollout-start 8 --window-starts free" in cfg.chosen_defaults
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg  # as run.json records it
    given = TrainConfig(kind="accel", observations="q", rollout_steps=4, window_starts="smoothed")
    assert (given.rollout_steps, given.rollout_start, given.chosen_defaults) == (4, 0, None)
    exact = TrainConfig(kind="accel")
    assert (exact.rollout_steps, exact.rollout_start, exact.chosen_defaults, exact.window_starts) == (0, 0, None, None)


def test_from_observations_the_energy_models_and_physical_take_their_own_learning_rate():
    for kind in ("structured", "phnn", "physical"):
        cls = learners.LEARNERS[kind]
        assert TrainConfig(kind=kind, observations="q").lr == cls.observed_lr < cls.default_lr
        assert TrainConfig(kind=kind).lr == cls.default_lr
    assert TrainConfig(kind="accel", observations="q").lr == learners.LEARNERS["accel"].default_lr


def test_the_smoothed_states_are_exact_on_a_quadratic_at_every_record():
    dt = 0.01
    t = dt * np.arange(30)
    q = np.stack([1 + 2 * t - 3 * t**2, -t**2], axis=-1)[None]
    value, slope = sensors.smoothed_states(q, dt)
    np.testing.assert_allclose(value[0], q[0], atol=1e-12)
    np.testing.assert_allclose(slope[0], np.stack([2 - 6 * t, -2 * t], axis=-1), atol=1e-10)
    with pytest.raises(ValueError, match="odd window"):
        sensors.smoothed_states(q, dt, window=8)


def test_an_observed_folder_starts_from_estimates_and_is_judged_against_the_truth(observed_finger, tmp_path):
    from pipeline.kinds import open_runs

    runs = tmp_path / "runs"
    for kind in ("accel", "hnn"):
        train(config(kind, **QUICK, lr=1e-3), observed_finger, runs / kind)
    steps = 40
    with open_runs(runs) as folder:
        idx = np.arange(folder.ds.trajectories("test"))
        t0 = folder.start_record
        assert folder.observed and t0 == estimate.prefix_records(folder.dt)
        exact = folder.ds.read("test", ["q_ind"], trajectories=idx)["q_ind"]
        np.testing.assert_array_equal(folder.read("test", idx)["q_ind"], exact[:, t0:])  # the truth from t0 on
        predicted = folder.rollout("test", idx, steps)
        start = folder._initial({"test": idx}, steps)
        observed = folder.ds.read("test", ["q_obs_ind"], trajectories=idx)["q_obs_ind"]
        np.testing.assert_array_equal(start.observed, observed[:, : t0 + 1])  # the prefix ends at the judged start
        smoothed, _ = sensors.estimate_state(observed[:, t0 + 1 - sensors.STATE_WINDOW : t0 + 1], folder.dt,
                                             at=sensors.STATE_WINDOW - 1)
        assert np.abs(predicted["accel"].q[:, 0] - smoothed).max() > 0  # each model's own estimate, not the smoother's
        floors = folder.floor_rollouts({"test": idx}, steps)["test"]
        assert list(floors) == ["mujoco_from_estimate", "mujoco_from_smoother"]
        error, smoother = (np.sqrt(np.mean((floors[name][0] - exact[:, t0 : t0 + steps + 1]) ** 2))
                           for name in floors)
        # MuJoCo from its own estimate over the prefix: what the noise costs a perfect model, well below what it
        # costs from the smoother's, and far below a learner's
        learned = np.sqrt(np.mean((predicted["hnn"].q - exact[:, t0 : t0 + steps + 1]) ** 2))
        assert 0 < error < smoother / 2 and error < learned
    train(config("accel", **{**QUICK, "observations": "exact"}), observed_finger, runs / "accel_exact")
    with pytest.raises(ValueError, match="different observations"):
        open_runs(runs)


def test_the_evaluation_records_the_observed_protocol(observed_finger, tmp_path):
    from pipeline.evaluation.evaluate import evaluate_runs

    runs = tmp_path / "runs"
    train(config("node", **QUICK, lr=1e-3), observed_finger, runs / "node")
    results = evaluate_runs(runs, max_trajectories=2, horizons_s=(0.5,))
    assert results.protocol.observations == "q"
    # docs/observations.md: judged from record 50, the end of a 0.5 s observed prefix, at the file's 100 Hz
    with Dataset(observed_finger) as ds:
        assert ds.dt == 0.01
    assert (results.protocol.start_record, results.protocol.prefix_s) == (50, 0.5)
    assert results.protocol.start_estimator == estimate.PREFIX_FIT
    assert set(results.splits["test"].floors) == {"mujoco_from_estimate", "mujoco_from_smoother"}
    assert results.splits["test"].models["node"].one_step is None


def test_the_command_line_refuses_bad_input_in_one_line(finger_h5, observed_finger, tmp_path, capsys):
    from pipeline.cli.main import main

    base = ["train", "--quiet", "--out", str(tmp_path / "run")]
    cases = [
        (["--data", str(finger_h5), "--learner", "accel", "--observations", "q", "--rollout-steps", "4"],
         "pipeline data --noise q=SIGMA"),
        (["--data", str(observed_finger), "--learner", "sysid", "--prior", str(Path(NOMINAL).with_name("joint.xml"))],
         "the prior has 1 joints"),
        (["--data", str(observed_finger), "--learner", "residual", "--observations", "q", "--prior",
          str(tmp_path)], "a folder with no checkpoint"),
    ]
    for argv, message in cases:
        assert main(base + argv) in (1, 2)
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, err
    assert not (tmp_path / "run").exists()


def test_train_from_observations_alone_works_says_its_default_and_records_it(observed_finger, tmp_path, capsys):
    from pipeline.cli.main import main
    from pipeline.records.run import read_run

    out = tmp_path / "accel"
    assert main(["train", "--data", str(observed_finger), "--learner", "accel", "--observations", "q", "--epochs", "1",
                 "--steps-per-epoch", "2", "--val-trajectories", "1", "--quiet", "--out", str(out)]) == 0
    said = capsys.readouterr().out.splitlines()
    assert said[0] == ("accel: --observations q trains on the multi-step output error: --rollout-steps 32 "
                       "--rollout-start 8 --window-starts free, the setting docs/observations.md recommends")
    recorded = read_run(out).train_config
    assert (recorded["rollout_steps"], recorded["rollout_start"]) == (32, 8) and recorded["chosen_defaults"]
    assert recorded["window_starts"] == "free"
