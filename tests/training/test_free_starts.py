"""Free window starts (``--window-starts free``): a parameter per start record, fitted with the weights and tied to
the next start by the continuity term (multiple shooting); physical's start from the observed angles alone."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from helpers import corrupted_copy
from pipeline import learners
from pipeline.learners import LearnerConfig
from pipeline.records.run import RUN_JSON
from pipeline.runs.checkpoint import LAST, load_checkpoint
from pipeline.training.shooting import StartTable, free_start_loss
from pipeline.training.splits import Trajectories
from pipeline.training.start import load_data
from pipeline.training.train import FREE_STARTS, TrainConfig, config, train

F64 = torch.float64
QUICK = dict(epochs=3, steps_per_epoch=30, rollout_steps=4, rollout_batch=16, val_trajectories=2, val_horizon_s=0.2,
             hidden=(16, 16), observations="q")


def _every_window(model, starts: StartTable, data: Trajectories, dt: float) -> tuple[torch.Tensor, torch.Tensor]:
    """(output error, continuity) over every window of S records from the table, in one batch."""
    k = starts.every
    b, j = (v.reshape(-1) for v in torch.meshgrid(torch.arange(starts.table.shape[0]),
                                                  torch.arange(starts.usable(k)), indexing="ij"))
    t = starts.records[j][:, None] + torch.arange(k + 1)[None]
    return learners.shooting_loss(model, starts.state(model, b, j), data.u[b[:, None], t[:, :-1]],
                                  data.q_obs[b[:, None], t[:, 1:]], dt, starts.state(model, b, j + 1))


def _learner(run_dir, name=LAST):
    saved = load_checkpoint(run_dir / name)
    model = learners.build(saved["train_config"]["kind"], LearnerConfig.from_dict(saved["learner_config"]))
    model.load_state_dict(saved["weights"])
    return model.eval(), saved


def test_the_free_starts_are_a_parameter_that_moves_and_lowers_the_loss(observed_finger, tmp_path):
    cfg = config("accel", **QUICK, lr=1e-3, start_lr=3e-2)
    run = train(cfg, observed_finger, tmp_path / "run")
    model, saved = _learner(tmp_path / "run")
    table = saved["optimizer"][FREE_STARTS]["table"]
    data = load_data(cfg, observed_finger, "cpu", torch.float32)
    starts = StartTable(data.train, cfg.rollout_steps)
    assert table.shape == starts.table.shape == (data.train.x.shape[0], starts.nodes, 2 * model.n)
    torch.testing.assert_close(starts.table.detach() * starts.scale, data.train.x[:, ::cfg.rollout_steps])
    assert (table - starts.estimate).abs().max() > 10 * cfg.start_lr  # moved, and more than one step's worth
    with torch.no_grad():
        from_smoother = sum(_every_window(model, starts, data.train, data.dt))
        starts.table.copy_(table)
        fitted = sum(_every_window(model, starts, data.train, data.dt))
    assert fitted < 0.9 * from_smoother  # the weights' own starts explain the observations better
    # what run.json says of them: every start, the continuity each epoch and at the end
    assert run.free_starts.nodes == starts.table.shape[0] * starts.nodes and run.free_starts.every == 4
    assert all(e.train_continuity is not None and math.isfinite(e.train_continuity) for e in run.history)
    assert run.free_starts.moved_qdot_rms > 0 and math.isfinite(run.free_starts.continuity)
    assert json.loads((tmp_path / "run" / RUN_JSON).read_text())["free_starts"]["every"] == 4


def test_the_continuity_term_vanishes_on_the_damped_oscillators_closed_form():
    """Starts on the exact solution of J q'' + B q' + K q = 0 are consistent: the term is RK4's error alone, and a
    start moved by delta gives the mean square delta^2 / (scale^2 2n)."""
    inertia, damping, stiffness, dt = 0.5, 0.3, 2.0, 0.01
    cfg = LearnerConfig(n=1, m=1, hidden=(4,), physical_init={"J": [inertia], "B": [damping], "K": [stiffness]})
    model = learners.build("physical", cfg, dtype=F64)
    decay, omega = damping / (2 * inertia), math.sqrt(stiffness / inertia - (damping / (2 * inertia)) ** 2)
    t = torch.arange(41, dtype=F64) * dt
    amplitude = torch.tensor([[0.3, -0.1], [0.2, 0.4]], dtype=F64)  # (A, B) of two trajectories
    phase = amplitude[:, :1] * torch.cos(omega * t) + amplitude[:, 1:] * torch.sin(omega * t)
    slope = -amplitude[:, :1] * omega * torch.sin(omega * t) + amplitude[:, 1:] * omega * torch.cos(omega * t)
    q = torch.exp(-decay * t) * phase
    qdot = torch.exp(-decay * t) * (slope - decay * phase)
    x = torch.stack([q, qdot], -1)
    data = Trajectories(x=x, xdot=torch.zeros_like(x), u=torch.zeros(2, 41, 1, dtype=F64), q_obs=q[..., None])
    starts = StartTable(data, every=8).to(F64)
    with torch.no_grad():
        output, continuity = _every_window(model, starts, data, dt)
        assert float(output) < 1e-18 and float(continuity) < 1e-18
        free = StartTable(data, every=8)
        free.table[:, 1:, 1] += 1e-3 / free.scale[1]  # every start but the first: q' off by 1 mrad/s
        x0 = free.state(model, torch.tensor([0, 1]), torch.tensor([0, 0]))
        _, moved = learners.shooting_loss(model, x0, data.u[:, :8], data.q_obs[:, 1:9], dt,
                                          free.state(model, torch.tensor([0, 1]), torch.tensor([1, 1])))
    # p = J q', so the state scale's momentum component sees J delta
    np.testing.assert_allclose(float(moved), (inertia * 1e-3 / float(model.p_scale[0])) ** 2 / 2, rtol=1e-6)
    with torch.no_grad(), pytest.raises(ValueError, match="spans 1 to 8 records, got 9"):
        free_start_loss(model, free, data, 9, 4, torch.Generator(), dt)


def test_a_resumed_run_restores_the_start_table_bit_for_bit(observed_finger, tmp_path):
    cfg = config("accel", **QUICK, lr=1e-3, seed=2)
    train(cfg, observed_finger, tmp_path / "whole")

    def interrupt(record):
        if record.epoch == 0:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(cfg, observed_finger, tmp_path / "split", progress=interrupt)
    halfway = torch.load(tmp_path / "split" / LAST, weights_only=True)
    assert halfway["epoch"] == 0 and halfway["optimizer"][FREE_STARTS]["table"].dtype == torch.float32
    train(cfg, observed_finger, tmp_path / "split", resume=True)
    whole, split = (torch.load(tmp_path / d / LAST, weights_only=True) for d in ("whole", "split"))
    assert torch.equal(whole["optimizer"][FREE_STARTS]["table"], split["optimizer"][FREE_STARTS]["table"])
    assert not torch.equal(halfway["optimizer"][FREE_STARTS]["table"], split["optimizer"][FREE_STARTS]["table"])
    assert all(torch.equal(whole["weights"][k], split["weights"][k]) for k in whole["weights"])
    assert json.loads((tmp_path / "whole" / RUN_JSON).read_text())["free_starts"] == \
        json.loads((tmp_path / "split" / RUN_JSON).read_text())["free_starts"]


def test_bad_window_start_options_are_refused_in_one_line(finger_h5, tmp_path, capsys):
    cases = [
        (dict(observations="q", window_starts="loose"), "unknown window_starts 'loose'"),
        (dict(window_starts="free"), "--window-starts free is --observations q's"),
        (dict(observations="q", continuity_weight=-1.0), "continuity_weight must be a finite number >= 0, got -1.0"),
        (dict(observations="q", continuity_weight=float("nan")), "continuity_weight must be a finite number"),
        (dict(observations="q", start_lr=0.0), "start_lr must be positive, got 0.0"),
        (dict(observations="q", window_starts="smoothed", start_lr=1e-3), "start_lr is the free window starts'"),
    ]
    for options, message in cases:
        with pytest.raises(ValueError, match=message) as err:
            TrainConfig(kind="accel", **options)
        assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match="free window starts every 101 records: expected 1 to 100"):
        StartTable(Trajectories(x=torch.zeros(2, 101, 2), xdot=torch.zeros(2, 101, 2), u=torch.zeros(2, 101, 1),
                                q_obs=torch.zeros(2, 101, 1)), 101)
    from pipeline.cli.main import main

    argv = ["train", "--data", str(finger_h5), "--learner", "accel", "--window-starts", "free", "--quiet",
            "--out", str(tmp_path / "run")]
    assert main(argv) in (1, 2)
    err = capsys.readouterr().err
    assert "--window-starts free is --observations q's" in err and err.count("\n") == 1
    assert not (tmp_path / "run").exists()


def test_runs_recorded_before_free_starts_read_as_started_from_the_smoother():
    observed = TrainConfig(kind="accel", observations="q").to_dict()
    for name in ("window_starts", "continuity_weight", "start_lr"):
        del observed[name]
    old = TrainConfig.from_dict(observed)
    assert (old.window_starts, old.start_lr) == ("smoothed", None)
    exact = TrainConfig(kind="accel").to_dict()
    del exact["window_starts"]
    assert TrainConfig.from_dict(exact).window_starts is None


def test_physical_starts_from_the_observed_angles_alone(observed_finger, tmp_path):
    """From q, physical's least-squares start is the weak form of the observed angles: a copy whose every other
    array is corrupted gives the same start, and its free dynamics M^-1 K and M^-1 D are those the exact labels'
    least-squares start gives."""
    corrupted = corrupted_copy(observed_finger, tmp_path / "corrupted.h5")
    runs = [train(config("physical", **QUICK), data, tmp_path / data.stem) for data in (observed_finger, corrupted)]
    assert runs[0].start.init == "least_squares" and runs[0].start.hold == learners.PASSIVE
    assert runs[0].learner_config["physical_init"] == runs[1].learner_config["physical_init"]
    exact = train(config("physical", **{**QUICK, "observations": "exact"}), observed_finger, tmp_path / "exact")
    assert exact.start.init == "least_squares"

    def free_dynamics(run):
        model = learners.build("physical", LearnerConfig.from_dict(run.learner_config), dtype=F64)
        matrices = {k: v.detach() for k, v in model.reduced_matrices().items()}
        return [torch.linalg.solve(matrices["M"], matrices[k]) for k in ("K", "D")]

    for observed, labelled in zip(free_dynamics(runs[0]), free_dynamics(exact), strict=True):
        assert float((observed - labelled).norm() / labelled.norm()) < 0.1


def test_physical_from_observations_without_free_responses_starts_at_random_and_says_why(tmp_path):
    from helpers import SIGMA
    from pipeline import load
    from pipeline.data.generate import generate_file
    from pipeline.sim.plan import DataConfig

    forced = generate_file(tmp_path / "forced.h5", load("joint"), DataConfig(trajectories=8, seconds=1.0, seed=4,
                                                                             mix=(("noise", 1.0),),
                                                                             noise=(("q", SIGMA),)))
    run = train(config("physical", **{**QUICK, "epochs": 1, "steps_per_epoch": 2}), forced, tmp_path / "auto")
    assert run.start.init == "random" and run.start.hold == ()
    assert "unforced samples (every control 0, as in free responses) in stretches of 41 records" in run.start.reason
    with pytest.raises(ValueError, match="in stretches of 41 records; the training split has 0: train with --init"):
        train(config("physical", **QUICK, init="least_squares"), forced, tmp_path / "asked")
