"""The round trip from a real finger's logs: the plant's observations exported as a logger writes them (truth stripped;
Parquet in rad on the grid's own stamps, CSV and LeRobot in degrees with jittered stamps), imported back, and every
stage run on them as on the internal file.

Where the imported inputs are the internal ones bit for bit (Parquet), sysid fits the same MJCF and the torch
learners train to the same weights; where resampling the jittered stamps changed them, the fit moves by far less
than its intervals and the learners by less than a change of seed."""

from __future__ import annotations

import re
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch

from helpers import SIGMA
from pipeline import load
from pipeline.cli.main import main
from pipeline.data.dataset import Dataset
from pipeline.data.export import export_lerobot
from pipeline.data.generate import generate_file
from pipeline.data.importer import ImportConfig, import_logs
from pipeline.data.logger import LoggerStyle, write_table
from pipeline.evaluation.evaluate import evaluate_runs
from pipeline.kinds import REGISTRY
from pipeline.kinds.sysid import FITTED_MJCF
from pipeline.learners.least_squares import noise_sigma
from pipeline.records.run import read_run
from pipeline.replay.replay import replay_runs
from pipeline.runs.checkpoint import CHECKPOINT, read_checkpoint
from pipeline.sim.fitted_mjcf import NOTE
from pipeline.sim.plan import DataConfig

PRIOR = Path(__file__).resolve().parent.parent / "models" / "finger.xml"
JITTER = 2e-4  # s: a logger's clock, well below the 10 ms record interval
SYSID = ["--sysid-trajectories", "1", "--sysid-iters", "2", "--rollout-threads", "1"]
TORCH = dict(epochs=3, steps_per_epoch=10, batch_size=256, rollout_steps=8, rollout_start=4, rollout_batch=16,
             val_trajectories=1, val_horizon_s=0.5, hidden=(16, 16), observations="q")
SOURCES = ("exact", "csv", "lerobot")


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> dict[str, Path]:
    """The plant's small dataset (the internal file) and its logs imported back for the nominal MJCF, each split's
    trajectories listed where the internal file has them."""
    folder = tmp_path_factory.mktemp("own_finger")
    plant = generate_file(folder / "plant.h5", load("finger_plant"),
                          DataConfig(trajectories=7, seconds=2.0, seed=5, threads=1, noise=(("q", SIGMA),)))
    with Dataset(plant) as ds:
        sizes = {s: ds.trajectories(s) for s in ds.splits}
    bounds = np.cumsum([0, *sizes.values()])
    splits = tuple((s, tuple(range(bounds[k], bounds[k + 1]))) for k, s in enumerate(sizes))
    logger = LoggerStyle(units="deg", jitter=JITTER, seed=1)
    write_table(plant, folder / "exact.parquet", "parquet", LoggerStyle(units="rad"))
    write_table(plant, folder / "logger.csv", "csv", logger)
    export_lerobot(plant, folder / "lerobot", observed=logger, dtype="float64")
    out = {"plant": plant}
    for name, src, units in (("exact", "exact.parquet", ()), ("csv", "logger.csv", (("*", "deg"),)),
                             ("lerobot", "lerobot", ())):  # LeRobot's info.json states its units
        out[name] = import_logs(load(PRIOR), [folder / src], folder / f"{name}.h5",
                                ImportConfig(splits=splits, units=units)).path
    return out


def test_logs_on_the_grid_come_back_bit_for_bit_and_jittered_ones_within_the_noise(logs):
    with Dataset(logs["plant"]) as internal, Dataset(logs["exact"]) as exact:
        assert exact.observation_only and not internal.observation_only
        for split in internal.splits:
            keys = ["q_obs", "q_obs_ind", "ctrl_obs"]
            a, b = internal.read(split, keys), exact.read(split, keys)
            for key in keys:
                np.testing.assert_array_equal(a[key], b[key])
    for name in ("csv", "lerobot"):
        with Dataset(logs["plant"]) as internal, Dataset(logs[name]) as imported:
            a, b = internal.read("train", ["q_obs", "ctrl_obs"]), imported.read("train", ["q_obs", "ctrl_obs"])
            records = b["q_obs"].shape[1]  # a jittered last stamp can fall short of the last grid time
            assert records >= a["q_obs"].shape[1] - 1
            change = b["q_obs"] - a["q_obs"][:, :records]
            # The stamps move by JITTER at most, so the angles by about |q'| JITTER: far below the encoders' noise.
            assert np.sqrt(np.mean(change**2)) < SIGMA / 5
            # A command holds from its stamp: where the jitter stamped it after its grid time, the grid time still
            # sees the one before (never any other).
            now, before = a["ctrl_obs"][:, :records], np.concatenate([a["ctrl_obs"][:, :1], a["ctrl_obs"]], 1)
            assert ((b["ctrl_obs"] == now) | (b["ctrl_obs"] == before[:, :records])).all()


@pytest.fixture(scope="module")
def sysid_runs(logs, tmp_path_factory) -> dict[str, Path]:
    """sysid fitted to the internal file (the nominal MJCF as --prior) and to each import (its own MJCF)."""
    folder = tmp_path_factory.mktemp("sysid_runs")
    out = {}
    for name in ("plant", "exact", "csv"):
        prior = ["--prior", str(PRIOR), "--observations", "q"] if name == "plant" else []  # implied on logs
        export = ["--export-mjcf", str(folder / f"{name}.xml")] if name == "csv" else []
        assert main(["train", "--data", str(logs[name]), "--learner", "sysid", "--runs", str(folder / name), "--quiet",
                     *SYSID, *prior, *export]) == 0
        out[name] = folder / name / "sysid"
    return out


def _fitted(run: Path) -> dict[str, tuple[float, float]]:
    return {p.name: (p.value, p.interval) for p in read_run(run).fit.parameters}


def test_sysid_fits_the_same_mjcf(sysid_runs):
    internal = read_checkpoint(sysid_runs["plant"] / CHECKPOINT)
    assert read_checkpoint(sysid_runs["exact"] / CHECKPOINT).xml == internal.xml  # the same inputs: the same fit
    assert _fitted(sysid_runs["exact"]) == _fitted(sysid_runs["plant"])
    ours, theirs = _fitted(sysid_runs["csv"]), _fitted(sysid_runs["plant"])
    assert ours.keys() == theirs.keys()
    for name, (value, interval) in ours.items():  # resampled inputs: the same fit within what the data resolves
        assert abs(value - theirs[name][0]) <= min(interval, theirs[name][1]), name
        assert abs(value - theirs[name][0]) <= 0.02 * abs(theirs[name][0]), name


def test_the_fitted_mjcf_keeps_the_priors_text_and_notes_every_change(sysid_runs):
    prior = PRIOR.read_text()
    exported = (sysid_runs["csv"].parent.parent / "csv.xml").read_text()
    assert exported == (sysid_runs["csv"] / FITTED_MJCF).read_text()
    fit = read_run(sysid_runs["csv"]).fit
    kept = [line for line in prior.splitlines() if not re.search(r'<(joint|spatial|fixed|motor)\b[^>]*name="', line)]
    lines = exported.splitlines()
    assert all(line in lines for line in kept)  # every comment, default class and untouched element, as written
    notes = [line for line in lines if NOTE in line]
    assert len(notes) == len({(p.element, p.of) for p in fit.parameters})
    for p in fit.parameters:
        assert any(f"{p.attribute} {p.prior:.6g} -> {p.value:.6g}" in note for note in notes), p.name
    ours = mujoco.MjModel.from_xml_string(exported)
    fitted = mujoco.MjModel.from_xml_string(read_checkpoint(sysid_runs["csv"] / CHECKPOINT).xml)
    for field in ("jnt_stiffness", "dof_damping", "dof_armature", "dof_frictionloss", "tendon_stiffness",
                  "tendon_damping", "actuator_gear"):
        np.testing.assert_array_equal(getattr(ours, field), getattr(fitted, field), err_msg=field)
    # MjSpec.to_xml writes the springs' rest lengths, which the prior leaves to the compiler, to 6 digits.
    np.testing.assert_allclose(ours.tendon_lengthspring, fitted.tendon_lengthspring, rtol=1e-6)


@pytest.mark.parametrize("kind", ["nn", "physical"])
def test_torch_learners_train_to_the_same_weights_or_within_seed_noise(logs, tmp_path, kind):
    learner = REGISTRY[kind]
    runs = {}
    for name, seed in (("plant", 0), ("exact", 0), ("csv", 0), ("plant", 1)):
        out = tmp_path / f"{name}_{seed}"
        record = learner.train(learner.configure({**TORCH, "seed": seed}), logs[name], out)
        runs[name, seed] = (read_checkpoint(out / CHECKPOINT).weights, record.best.val_rollout_rmse)
    internal, exact = runs["plant", 0][0], runs["exact", 0][0]
    assert internal.keys() == exact.keys() and all(torch.equal(internal[k], exact[k]) for k in internal)
    resampled = abs(runs["csv", 0][1] - runs["plant", 0][1])
    seeds = abs(runs["plant", 1][1] - runs["plant", 0][1])
    assert resampled < seeds  # the jittered stamps move the run by less than another seed does


def test_exact_labels_are_refused_on_logs(logs, capsys):
    assert main(["train", "--data", str(logs["csv"]), "--learner", "nn", "--out", "unused", "--observations",
                 "exact"]) == 2
    err = capsys.readouterr().err.strip()
    assert "holds recorded logs, no simulator truth" in err and "\n" not in err
    assert not Path("unused").exists()


def test_evaluate_and_replay_run_on_the_imported_file(logs, sysid_runs, tmp_path):
    runs = sysid_runs["csv"].parent
    learner = REGISTRY["nn"]
    learner.train(learner.configure(TORCH), logs["csv"], runs / "nn")
    record = evaluate_runs(runs, horizons_s=(1.0,))
    assert set(record.models) == {"nn", "sysid"}
    for split in record.splits.values():
        assert not split.floors and set(split.models) == {"nn", "sysid"}  # no floor: the file has no truth
    with Dataset(logs["csv"]) as ds:
        held_out = np.concatenate([ds.read(s, ["q_obs_ind"])["q_obs_ind"][:, 50:] for s in ("test", "test_ood")])
    sigma = noise_sigma(held_out)
    np.testing.assert_allclose(sigma, SIGMA, rtol=0.3)  # the estimate finds the encoders' noise
    assert record.dataset.truth == "none"
    assert "| observed (recorded logs) | 0 |" in (runs / "results.md").read_text()
    note = next(n for n in record.notes if n.startswith("recorded logs (truth: none)"))
    assert "judged against the observed q" in note and f"mcp_abd {sigma[0]:.2g}" in note
    out = replay_runs(runs, 0, tmp_path / "mine.rrd", horizon_s=1.0)
    assert out.is_file() and out.stat().st_size > 0


def test_the_ladder_runs_on_the_imported_file(logs, tmp_path, capsys):
    """``ladder --data``: every rung asked for from the logs' noisy q, judged against the observed q, and the residual
    against its prior there; the nominal finger's and plant's targets do not apply."""
    from pipeline.benchmarks import ladder
    from pipeline.records.ladder import load_ladder

    budget = ["--set", "sysid:trajectories=1", "--set", "sysid:max_iters=1", "--set", "sysid:rollout_threads=1",
              "--set", "residual:steps=2", "--set", "residual:windows=2", "--set", "residual:window_s=0.1",
              "--set", "residual:validate_every=2", "--set", "residual:rollout_threads=1"]
    argv = ["ladder", "--data", str(logs["csv"]), "--prior", str(PRIOR), "--out", str(tmp_path / "ladder"),
            "--learners", "accel,sysid,residual", "--seeds", "1", "--lr-factors", "1", "--rollout-steps", "2",
            "--search-epochs", "1", "--epochs", "1", "--steps-per-epoch", "2", "--patience", "1", "--workers", "1",
            "--horizons", "1", "--max-trajectories", "2", *budget]
    assert main(argv) == 0
    record = load_ladder(tmp_path / "ladder" / ladder.LADDER_JSON)
    assert [c.name for c in record.conditions] == ["q_data", "q_data_smoothed"]
    assert record.reference == ladder.OBSERVED and "against the observed q" in ladder.ladder_block(record)
    cells = record.cells["q_data"]["test"]
    assert all(cells[k].median > 0 for k in ("accel", "sysid", "residual"))
    smoothed = record.cells["q_data_smoothed"]["test"]
    assert smoothed["accel"].median > 0 and smoothed["sysid"] is None  # the ablation: the learners with windows
    assert record.floors["q_data"]["test"] is None  # no truth: no floor
    assert {t.name for t in record.targets} == {"residual_vs_sysid q_data"}
    verdict = next(t for t in record.targets if t.split == "test")
    assert verdict.value == pytest.approx(cells["residual"].median / cells["sysid"].median)
    assert "--nominal, --plant or --full" in _refused(["ladder", "--data", str(logs["csv"]), "--nominal",
                                                       str(logs["plant"])], capsys)


def _refused(argv: list[str], capsys) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err
    return err
