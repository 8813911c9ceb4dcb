"""Training: parameter recovery, determinism, resume, rejection of mismatched data, divergence, CLI."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from pipeline import load
from pipeline.cli.main import main
from pipeline.data import dataset
from pipeline.data.dataset import coordinate_keys
from pipeline.data.generate import generate_file
from pipeline.kinds.learned import load_learner
from pipeline.records.run import RUN_JSON
from pipeline.runs.checkpoint import CHECKPOINT, LAST, check_dimensions, load_checkpoint
from pipeline.sim.plan import DataConfig
from pipeline.training.train import TrainConfig, TrainingError, config, cosine_lr, train


def test_physical_recovers_joint_parameters(joint_h5, tmp_path):
    cfg = TrainConfig(kind="physical", epochs=12, steps_per_epoch=50, rollout_steps=0,
                      hidden=(32, 32), val_trajectories=4, val_horizon_s=0.5, seed=0)
    run = train(cfg, joint_h5, tmp_path / "run")
    got = {k: run.identified[k][0] for k in ("J", "B", "K")}
    mj = load("joint").mj
    true = {"J": 0.523, "B": float(mj.dof_damping[0]), "K": float(mj.jnt_stiffness[0])}
    for name, value in true.items():
        assert got[name] == pytest.approx(value, rel=0.05), f"{name}: identified {got[name]:.4f}, MJCF {value:.4f}"


def _weights(run_dir):
    return load_checkpoint(run_dir / LAST)["weights"]


def test_same_seed_same_weights_and_other_seed_differs(joint_h5, tmp_path, fast):
    cfg = TrainConfig(kind="phnn", seed=3, **fast)
    train(cfg, joint_h5, tmp_path / "a")
    train(cfg, joint_h5, tmp_path / "b")
    train(TrainConfig(kind="phnn", seed=4, **fast), joint_h5, tmp_path / "c")
    a, b, c = _weights(tmp_path / "a"), _weights(tmp_path / "b"), _weights(tmp_path / "c")
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], c[k]) for k in a)


def test_resume_equals_uninterrupted_run(joint_h5, tmp_path, fast):
    cfg = TrainConfig(kind="node", seed=5, **fast)
    train(cfg, joint_h5, tmp_path / "whole")

    def interrupt(record):
        if record.epoch == 0:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(cfg, joint_h5, tmp_path / "split", progress=interrupt)
    assert load_checkpoint(tmp_path / "split" / LAST)["epoch"] == 0
    train(cfg, joint_h5, tmp_path / "split", resume=True)
    whole, split = _weights(tmp_path / "whole"), _weights(tmp_path / "split")
    assert all(torch.equal(whole[k], split[k]) for k in whole)
    history = json.loads((tmp_path / "split" / RUN_JSON).read_text())["history"]
    assert [h["epoch"] for h in history] == [0, 1, 2]


def test_resume_on_another_dataset_is_rejected(joint_h5, finger_h5, tmp_path, fast):
    train(TrainConfig(kind="nn", **fast), joint_h5, tmp_path / "r")
    with pytest.raises(ValueError, match=r"trained on joint \(n=1, m=1\) does not fit"):
        train(TrainConfig(kind="nn", **fast), finger_h5, tmp_path / "r", resume=True)


def test_resume_on_a_changed_dataset_is_rejected(joint_h5, tmp_path, fast):
    other = generate_file(tmp_path / "other.h5", load("joint"), DataConfig(trajectories=24, seconds=4.0, seed=9))
    train(TrainConfig(kind="nn", **fast), joint_h5, tmp_path / "r")
    with pytest.raises(ValueError, match="not on this dataset"):
        train(TrainConfig(kind="nn", **fast), other, tmp_path / "r", resume=True)


def test_resuming_a_finished_run_changes_nothing(joint_h5, tmp_path, fast):
    cfg = TrainConfig(kind="node", **{**fast, "patience": 1, "epochs": 6})
    first = train(cfg, joint_h5, tmp_path / "r")
    weights = load_checkpoint(tmp_path / "r" / CHECKPOINT)["weights"]
    again = train(cfg, joint_h5, tmp_path / "r", resume=True)
    assert again == first
    after = load_checkpoint(tmp_path / "r" / CHECKPOINT)["weights"]
    assert all(torch.equal(weights[k], after[k]) for k in weights)


def test_a_fresh_run_into_a_used_folder_drops_the_old_record(joint_h5, tmp_path, fast):
    train(TrainConfig(kind="nn", **fast), joint_h5, tmp_path / "r")

    def interrupt(record):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(TrainConfig(kind="node", **fast), joint_h5, tmp_path / "r", progress=interrupt)
    assert not (tmp_path / "r" / RUN_JSON).exists()


def test_resume_with_another_config_is_rejected(joint_h5, tmp_path, fast):
    train(TrainConfig(kind="nn", **fast), joint_h5, tmp_path / "r")
    with pytest.raises(ValueError, match="config differs"):
        train(TrainConfig(kind="nn", **{**fast, "epochs": 5}), joint_h5, tmp_path / "r", resume=True)


def test_checkpoint_loads_weights_only_and_rejects_other_dataset(joint_h5, finger_h5, tmp_path, fast):
    train(TrainConfig(kind="hnn", **fast), joint_h5, tmp_path / "r")
    payload = torch.load(tmp_path / "r" / CHECKPOINT, weights_only=True)
    assert payload["dataset"]["sha256"] == dataset.sha256(joint_h5)
    assert payload["dataset"]["schema_version"] == dataset.SCHEMA_VERSION
    model = load_learner(tmp_path / "r")
    assert model.kind == "hnn"
    finger = dataset.Dataset(finger_h5)
    with pytest.raises(ValueError, match=r"trained on joint \(n=1, m=1\) does not fit .*finger") as err:
        check_dimensions(payload["learner_config"]["n"], payload["learner_config"]["m"],
                         payload["dataset"]["model_name"], finger, coordinate_keys(finger, "auto"))
    assert "\n" not in str(err.value)


def test_nan_in_loss_stops_cleanly_and_keeps_last_good_checkpoint(joint_h5, tmp_path, fast):
    cfg = TrainConfig(kind="structured", **fast)
    with pytest.raises(TrainingError, match="diverged at epoch 1.*kept the checkpoint of epoch 0"):
        train(cfg, joint_h5, tmp_path / "r", fail_at_step=fast["steps_per_epoch"] + 3)
    payload = load_checkpoint(tmp_path / "r" / CHECKPOINT)
    assert payload["epoch"] == 0
    assert all(torch.isfinite(v).all() for v in payload["weights"].values() if v.is_floating_point())
    assert json.loads((tmp_path / "r" / RUN_JSON).read_text())["stopped"].startswith("diverged")


def test_rollout_loss_changes_training(joint_h5, tmp_path, fast):
    # The same windows are drawn either way (rollout_steps fixes the sampling); only the weight of
    # their loss differs, so the weights can differ only through the rollout loss's gradient.
    with_loss = train(TrainConfig(kind="node", seed=0, **fast), joint_h5, tmp_path / "with")
    train(TrainConfig(kind="node", seed=0, **{**fast, "rollout_weight": 0.0}), joint_h5, tmp_path / "without")
    a, b = _weights(tmp_path / "with"), _weights(tmp_path / "without")
    assert not all(torch.equal(a[k], b[k]) for k in a)
    assert all(h.train_rollout_loss > 0 for h in with_loss.history)


def test_bad_configs_are_rejected():
    with pytest.raises(ValueError, match="unknown learner 'mlp'"):
        TrainConfig(kind="mlp")
    with pytest.raises(ValueError, match="nn has no vector field"):
        TrainConfig(kind="nn", loss="derivative")
    with pytest.raises(ValueError, match="unknown preset 'fast'"):
        config("nn", preset="fast")
    with pytest.raises(ValueError, match="epochs must be >= 1"):
        TrainConfig(epochs=0)


def test_default_learning_rate_is_the_kinds_own():
    from pipeline.learners import LEARNERS

    for kind, cls in LEARNERS.items():
        assert TrainConfig(kind=kind).lr == cls.default_lr
    assert TrainConfig(kind="physical", lr=0.5).lr == 0.5
    assert config("hnn", preset="paper").lr == 1e-3 and config("hnn", preset="paper").preset == "paper"


def test_default_options_are_the_kinds_own_and_the_paper_preset_keeps_its_networks():
    from pipeline.learners import LEARNERS

    for kind, cls in LEARNERS.items():
        cfg = TrainConfig(kind=kind)
        assert cfg.quadratic_init == cls.default_options.get("quadratic_init", False), kind
        assert cfg.separable == cls.default_options.get("separable", False), kind
    assert TrainConfig(kind="phnn").separable and TrainConfig(kind="phnn").quadratic_init
    assert not TrainConfig(kind="phnn", separable=False).separable
    assert not config("phnn", preset="paper").quadratic_init and not config("hnn", preset="paper").separable


def test_cosine_schedule_decays_from_lr_to_lr_final_and_stays():
    values = [cosine_lr(s, total_steps=100, lr=1e-2, lr_final=1e-4) for s in (0, 50, 100, 150)]
    assert values == pytest.approx([1e-2, 0.5 * (1e-2 + 1e-4), 1e-4, 1e-4], rel=1e-12)


def test_an_older_checkpoint_of_the_physical_model_still_loads(joint_h5, tmp_path, fast):
    train(TrainConfig(kind="physical", **fast), joint_h5, tmp_path / "r")
    new = load_learner(tmp_path / "r")
    payload = load_checkpoint(tmp_path / "r" / CHECKPOINT)
    # what runs wrote before `physical` was a kind: structured with physical=True, no preset
    payload["train_config"] = {**payload["train_config"], "kind": "structured", "physical": True}
    del payload["train_config"]["preset"]
    payload["learner_config"] = {**payload["learner_config"], "physical": True}
    torch.save(payload, tmp_path / "r" / CHECKPOINT)
    old = load_learner(tmp_path / "r")
    assert old.kind == "physical"
    x = torch.tensor([[0.3, 0.1]])
    assert torch.equal(old.step(x, torch.zeros(1, 1), 0.01), new.step(x, torch.zeros(1, 1), 0.01))


def test_a_structured_checkpoint_that_names_no_diagonal_map_keeps_the_softplus(joint_h5, tmp_path, fast):
    train(TrainConfig(kind="structured", **fast), joint_h5, tmp_path / "r")
    new = load_learner(tmp_path / "r")
    payload = load_checkpoint(tmp_path / "r" / CHECKPOINT)
    assert payload["learner_config"]["cholesky_diagonal"] == "positive" == new.config.cholesky_diagonal
    del payload["learner_config"]["cholesky_diagonal"]  # as a checkpoint that does not record it
    torch.save(payload, tmp_path / "r" / CHECKPOINT)
    old = load_learner(tmp_path / "r")
    assert old.config.cholesky_diagonal == "softplus"
    q = torch.tensor([[0.3]], dtype=old.q_scale.dtype)
    assert not torch.equal(old.inverse_mass_matrix(q), new.inverse_mass_matrix(q))  # the same weights, its own map
    last = load_checkpoint(tmp_path / "r" / LAST)
    del last["learner_config"]["cholesky_diagonal"]
    torch.save(last, tmp_path / "r" / LAST)
    with pytest.raises(ValueError, match="built with cholesky_diagonal softplus, this code builds it with positive") \
            as err:
        train(TrainConfig(kind="structured", **fast), joint_h5, tmp_path / "r", resume=True)
    assert "\n" not in str(err.value)


def test_older_run_records_of_the_physical_model_are_read_as_its_kind():
    old = {**TrainConfig(kind="structured").to_dict(), "physical": True}
    del old["preset"]
    assert TrainConfig.from_dict(old).kind == "physical"


FAST_ARGS = ["--epochs", "2", "--steps-per-epoch", "5", "--batch-size", "128", "--hidden", "16,16",
             "--rollout-steps", "3", "--quiet"]


@pytest.mark.parametrize(("flags", "kind"), [
    (["--learner", "nn"], "nn"),
    (["--learner", "accel", "--rollout-start", "1", "--rollout-grow-every", "1"], "accel"),
    (["--learner", "node", "--loss", "derivative", "--rollout-weight", "0.5"], "node"),
    (["--learner", "hnn", "--integrator", "midpoint", "--rollout-steps", "0"], "hnn"),
    (["--learner", "phnn", "--dtype", "float64", "--lr", "0.001", "--weight-decay", "1e-5"], "phnn"),
    (["--learner", "structured", "--coordinates", "full", "--activation", "softplus", "--seed", "1"], "structured"),
    (["--learner", "physical", "--patience", "1", "--device", "cpu"], "physical"),
    (["--learner", "nn", "--loss", "next_state", "--rollout-steps", "0"], "nn"),
])
def test_cli_train_flags(finger_h5, tmp_path, capsys, flags, kind):
    out = tmp_path / "run"
    assert main(["train", "--data", str(finger_h5), "--out", str(out), *flags, *FAST_ARGS]) == 0
    assert (out / CHECKPOINT).is_file() and (out / RUN_JSON).is_file()
    assert json.loads((out / RUN_JSON).read_text())["train_config"]["kind"] == kind
    assert "rollout RMSE" in capsys.readouterr().out


def test_cli_paper_preset_and_resume(joint_h5, tmp_path, capsys):
    out = tmp_path / "paper"
    args = ["train", "--data", str(joint_h5), "--learner", "hnn", "--out", str(out), "--preset", "paper",
            "--epochs", "3", "--hidden", "16,16", "--quiet"]
    assert main(args) == 0
    cfg = json.loads((out / RUN_JSON).read_text())["train_config"]
    assert (cfg["lr"], cfg["weight_decay"], cfg["batch_size"], cfg["paper_table"]) == (1e-3, 1e-4, 750, True)
    assert cfg["preset"] == "paper"  # the protocol is recorded, for the evaluation to read
    assert main([*args, "--resume"]) == 0  # already complete: resumes to the same end


def test_cli_errors_are_one_line(joint_h5, finger_h5, tmp_path, capsys):
    assert main(["train", "--data", str(tmp_path / "none.h5"), "--learner", "nn", "--out", str(tmp_path / "r")]) == 1
    assert "dataset not found" in capsys.readouterr().err
    assert main(["train", "--data", str(finger_h5), "--learner", "nn", "--out", str(tmp_path / "r"),
                 "--preset", "paper"]) == 1
    err = capsys.readouterr().err
    assert "no paper_table" in err and err.count("\n") == 1
    assert main(["train", "--data", str(joint_h5), "--learner", "nn", "--out", str(tmp_path / "r"),
                 "--coordinates", "independent"]) == 1
    assert "no independent coordinates" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # --model is an MJCF (data, import); the learner is --learner
        main(["train", "--data", str(joint_h5), "--model", "nn", "--out", str(tmp_path / "r")])
    assert "required: --learner" in capsys.readouterr().err


def test_identified_values_are_in_run_json(joint_h5, tmp_path, fast):
    cfg = TrainConfig(kind="physical", **fast)
    run = train(cfg, joint_h5, tmp_path / "r")
    assert set(run.identified) >= {"J", "K", "B", "k", "b"}
    assert np.isfinite(run.identified["J"]).all()


def test_cli_trains_several_learners_into_a_runs_folder_as_if_alone(joint_h5, tmp_path, capsys):
    args = ["--epochs", "2", "--steps-per-epoch", "5", "--batch-size", "64", "--hidden", "8,8", "--quiet"]
    assert main(["train", "--data", str(joint_h5), "--learner", "hnn,nn", "--runs", str(tmp_path / "runs"), *args]) == 0
    assert main(["train", "--data", str(joint_h5), "--learner", "nn", "--out", str(tmp_path / "alone"), *args]) == 0
    together, alone = _weights(tmp_path / "runs" / "nn"), _weights(tmp_path / "alone")
    assert all(torch.equal(together[k], alone[k]) for k in alone)  # the earlier run in the process changes nothing
    assert (tmp_path / "runs" / "hnn" / RUN_JSON).is_file()
    capsys.readouterr()
    assert main(["train", "--data", str(joint_h5), "--learner", "nn,node", "--out", str(tmp_path / "x")]) == 2
    assert "give one learner" in capsys.readouterr().err
    assert main(["train", "--data", str(joint_h5), "--learner", "nn"]) == 2
    assert "--out RUN_FOLDER" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["train", "--data", str(joint_h5), "--learner", "nn,lstm", "--runs", str(tmp_path / "y")])
    assert "expected learners among" in capsys.readouterr().err


def test_plateau_stopping_ignores_a_noisy_dip_that_best_stopping_takes():
    from pipeline.training.train import stale_epochs

    # Falling steadily by 5 % an epoch, with one lucky dip at epoch 2.
    values = [1.0, 0.95, 0.5, 0.86, 0.81, 0.77, 0.74, 0.70, 0.67, 0.63]
    history = [{"epoch": k, "val_rollout_rmse": v} for k, v in enumerate(values)]
    assert stale_epochs(history, TrainConfig(stop="best")) == 7  # nothing beat the dip since epoch 2
    assert stale_epochs(history, TrainConfig(stop="plateau")) == 0  # the smoothed curve still falls
    flat = history + [{"epoch": 10 + k, "val_rollout_rmse": 0.63} for k in range(20)]
    assert stale_epochs(flat, TrainConfig(stop="plateau", min_improvement=0.01)) >= 5  # until it levels off
    with pytest.raises(ValueError, match="unknown stop"):
        TrainConfig(stop="never")


def test_least_squares_start_identifies_the_finger_from_mujoco_data(finger_h5):
    """The equation-error fit of the training split alone gives every separately identifiable J, K,
    B, k, b of the finger's MJCF within 2 % (MuJoCo's own data, nothing read from the model)."""
    from pipeline.evaluation.identification import parameter_comparison
    from pipeline.training.train import learner_config, load_data, resolve_start

    cfg = TrainConfig(kind="physical", init="least_squares", constant_force=True)
    data = load_data(cfg, finger_h5, "cpu", torch.float32)
    init = dict(learner_config(cfg, data.ds, data.train, resolve_start(cfg, data.train)).physical_init)
    rows = parameter_comparison({k: init[k] for k in "JKBkb"}, load("finger").mj, [],
                                data.ds.root("constraint_matrix")).parameters
    worst = max((r for r in rows if not r.dependent), key=lambda r: abs(r.error_pct))
    assert abs(worst.error_pct) < 2.0, worst


def test_least_squares_start_and_constant_force_are_the_physical_models_only():
    with pytest.raises(ValueError, match="start physical parameters, which phnn does not have"):
        TrainConfig(kind="phnn", init="least_squares")
    with pytest.raises(ValueError, match="unknown init 'zeros'"):
        TrainConfig(kind="physical", init="zeros")
    assert TrainConfig(kind="physical").hold == ("J", "K", "B", "k", "b")  # held at the least-squares start
    assert TrainConfig(kind="physical", init="random").hold == ()  # never held at a random start unless told
    # runs written before these options existed read back as what they were
    old = {k: v for k, v in TrainConfig(kind="physical").to_dict().items() if k not in ("init", "constant_force")}
    upgraded = TrainConfig.from_dict(old)
    assert (upgraded.init, upgraded.constant_force) == ("random", False)


def test_held_parameters_stay_at_their_least_squares_start(joint_h5, tmp_path, fast):
    cfg = TrainConfig(kind="physical", init="least_squares", constant_force=True, hold=("J", "K", "B"), **fast)
    run = train(cfg, joint_h5, tmp_path / "r")
    start = dict(load_learner(tmp_path / "r").config.physical_init)
    for name in ("J", "K", "B"):  # held exactly (to the float32 the guesses are applied in)
        assert run.identified[name] == pytest.approx(start[name], rel=1e-6)
    assert run.identified["f"] != pytest.approx(start["f"], rel=1e-6)  # the rest trains
    with pytest.raises(ValueError, match="hold names physical parameters among"):
        TrainConfig(kind="physical", hold=("G",))


LIGHT_LINK = """<mujoco model="light_link">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" gravity="0 0 0"/>
  <worldbody>
    <body name="link">
      <joint name="hinge" axis="0 1 0" range="-1.5 1.5" armature="0.0002" damping="0.05" stiffness="1"/>
      <inertial pos="0 0 0" mass="0.001" diaginertia="1e-9 1e-9 1e-9"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="torque" joint="hinge" ctrlrange="-0.5 0.5"/>
  </actuator>
</mujoco>
"""


def test_least_squares_start_of_mechanics_faster_than_a_record_rolls_out_finitely(tmp_path):
    """A light, damped link (a fingertip's B / J, as on the Menagerie's Shadow hand) decays within a fraction
    of a record: one RK4 step per record grows instead, so the start takes the substeps it needs."""
    from pipeline.learners import stable_substeps

    (tmp_path / "light_link.xml").write_text(LIGHT_LINK)
    h5 = generate_file(tmp_path / "light.h5", load(tmp_path / "light_link.xml"),
                       DataConfig(trajectories=12, seconds=2.0, seed=0, mix=(("free", 0.5), ("noise", 0.5)),
                                  threads=1))
    cfg = TrainConfig(kind="physical", epochs=1, steps_per_epoch=5, val_trajectories=4, val_horizon_s=0.3,
                      hidden=(32, 32))
    run = train(cfg, h5, tmp_path / "r")
    assert run.best.val_rollout_rmse < 0.2  # rad: one RK4 step per record grows without bound
    assert run.start.init == "least_squares" and run.learner_config["substeps"] > 1
    # B / J = 250 /s over a 0.02 s record: lambda dt = -5, past RK4's stable real interval (about -2.79)
    fast = dataclasses.replace(load_learner(tmp_path / "r").config, substeps=1)
    assert stable_substeps(fast, 0.02) == 2 and stable_substeps(fast, 0.01) == 1


def test_tensorboard_curves_hold_the_run_records_history_and_a_resume_does_not_duplicate(joint_h5, tmp_path, fast):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from pipeline.runs.curves import CURVES

    def scalars(run_dir, tag):
        acc = EventAccumulator(str(run_dir / CURVES))
        acc.Reload()
        return [(e.step, e.value) for e in acc.Scalars(tag)]

    cfg = TrainConfig(kind="node", tensorboard=True, **fast)
    run = train(cfg, joint_h5, tmp_path / "r")
    history = [(r.epoch, r.val_rollout_rmse) for r in run.history]
    assert scalars(tmp_path / "r", "val/rollout_q_rmse_rad") == [(e, pytest.approx(v, rel=1e-6)) for e, v in history]
    assert len(scalars(tmp_path / "r", "loss/train")) == len(run.history)
    # a run stopped in epoch 2, then resumed: every epoch once, as in an uninterrupted run
    longer = TrainConfig(kind="node", tensorboard=True, **{**fast, "epochs": 4})
    with pytest.raises(TrainingError):
        train(longer, joint_h5, tmp_path / "s", fail_at_step=2 * fast["steps_per_epoch"] + 1)
    train(longer, joint_h5, tmp_path / "s", resume=True)
    assert [step for step, _ in scalars(tmp_path / "s", "loss/train")] == [0, 1, 2, 3]
    train(TrainConfig(kind="node", tensorboard=False, **fast), joint_h5, tmp_path / "r")  # a fresh run drops curves
    assert not (tmp_path / "r" / CURVES).exists()
