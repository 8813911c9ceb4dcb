"""Evaluation: metrics against hand-computed values, MuJoCo floors, the report and its figures, bad input."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from pipeline.data import dataset
from pipeline.evaluation.evaluate import evaluate_runs, select_trajectories
from pipeline.evaluation.metrics import power_balance, relative_energy_error
from pipeline.evaluation.report import FIGURES_DIR, RESULTS_JSON, RESULTS_MD, readme_summary, results_markdown
from pipeline.records.results import EvaluationResults, load
from pipeline.sim.mechanics import Mechanics
from pipeline.sim.models import from_xml
from pipeline.training.train import config, train

KINDS = ("nn", "node", "accel", "physical")
SPLIT_FIGURES = ("trajectory", "phase_portrait", "phase_comparison", "energy", "error_boxes", "error_growth",
                 "energy_error")


def _train_runs(h5, runs_dir, fast, preset=None):
    for kind in KINDS:
        if preset == "paper" and kind == "accel":  # the paper's table has no q''
            continue
        train(config(kind, preset=preset, **fast), h5, runs_dir / kind)
    return runs_dir


@pytest.fixture(scope="module")
def joint_runs(joint_h5, tmp_path_factory, fast):
    # The paper's preset, shortened: the protocol comes from run.json, whatever the folder is called.
    return _train_runs(joint_h5, tmp_path_factory.mktemp("runs") / "joint", {**fast, "epochs": 10}, preset="paper")


@pytest.fixture(scope="module")
def finger_runs(finger_h5, tmp_path_factory, fast):
    return _train_runs(finger_h5, tmp_path_factory.mktemp("runs") / "finger", fast)


@pytest.fixture(scope="module")
def joint_results(joint_runs):
    return evaluate_runs(joint_runs, horizons_s=(0.5, 1.0), splits=("test",)).to_dict()


@pytest.fixture(scope="module")
def finger_results(finger_runs):
    return evaluate_runs(finger_runs, horizons_s=(0.2, 1.0, 20.0), max_trajectories=3).to_dict()


# ----------------------------------------------------------------------------- selection


def test_trajectory_selection_by_excitation():
    kinds = ["noise", "free", "chirp", "free_velocity", "free"]
    assert select_trajectories(kinds, None, None, "test").tolist() == [0, 1, 2, 3, 4]
    assert select_trajectories(kinds, ("free", "free_velocity"), None, "test").tolist() == [1, 3, 4]
    assert select_trajectories(kinds, ("free",), 1, "test").tolist() == [1]
    with pytest.raises(ValueError, match="no trajectories of excitation \\['steps'\\]"):
        select_trajectories(kinds, ("steps",), None, "test")


# ----------------------------------------------------------------------------- MuJoCo: energy and floors


@pytest.mark.parametrize("name", ["joint", "finger"])
def test_the_truth_through_the_q_p_map_keeps_mujocos_energy_and_power_balance(name, joint_h5, finger_h5):
    ds = dataset.Dataset({"joint": joint_h5, "finger": finger_h5}[name])
    coords = dataset.coordinates(ds, "auto")
    qk, pk = coords.keys()[:2]
    a = ds.read("test", [qk, pk, "ctrl", "energy_kinetic", "energy_potential"])
    mech = Mechanics(from_xml(ds.model_xml), reduced=coords.reduced)
    truth = mech.motion(a[qk], a[pk], a["ctrl"])
    recorded = a["energy_kinetic"] + a["energy_potential"]
    # the (q, p) -> (qpos, qvel) map reproduces the simulated energy up to the soft equality's violation
    assert np.max(relative_energy_error(truth.total, recorded)) < (1e-12 if name == "joint" else 1e-3)
    residual, dhdt = power_balance(truth.total, truth.power_in, truth.power_out, ds.dt)
    # joint and tendon dampers and the actuators explain dH/dt (joint dampers alone leave ~6 % on the finger)
    assert np.sqrt(np.mean(residual**2)) < 0.02 * np.sqrt(np.mean(dhdt**2))


def test_diverged_states_give_nan_energy_not_an_error(joint_h5):
    ds = dataset.Dataset(joint_h5)
    mech = Mechanics(from_xml(ds.model_xml))
    q = np.array([[[0.1], [np.nan], [1e12]]])
    m = mech.motion(q, np.zeros_like(q), np.zeros((1, 3, 1)))
    assert np.isfinite(m.total[0, 0]) and np.isnan(m.total[0, 1:]).all()


# ----------------------------------------------------------------------------- the report


def _check_outputs(runs_dir, results):
    on_disk = json.loads((runs_dir / RESULTS_JSON).read_text())
    assert on_disk == results
    assert (runs_dir / RESULTS_MD).read_text() == results_markdown(load(runs_dir / RESULTS_JSON))
    for rel in results["figures"]:
        data = (runs_dir / rel).read_bytes()
        assert len(data) > 1000 and data.startswith(b"\x89PNG"), rel
    expected = {"loss_curves", "identified_parameters"} | {f"{s}_{f}" for s in results["splits"] for f in SPLIT_FIGURES}
    assert {p.rsplit("/", 1)[1].removesuffix(".png") for p in results["figures"]} == expected
    assert all(p.startswith(f"{FIGURES_DIR}/") for p in results["figures"])
    assert not list(runs_dir.glob(".*.tmp")) and not list((runs_dir / FIGURES_DIR).glob(".*.tmp"))


def test_joint_evaluation_writes_every_output(joint_runs, joint_results):
    r = joint_results
    _check_outputs(joint_runs, r)
    assert list(r["models"]) == ["nn", "node", "physical"]
    assert r["protocol"]["paper"] and any("excitation filter" in n for n in r["notes"])
    assert not r["protocol"]["conservative"]
    test = r["splits"]["test"]
    assert [(h["label"], h["clipped"], h["for_targets"]) for h in test["horizons"]] == [
        ("0.5s", False, False), ("1s", False, False), ("5s", True, True), ("10s", True, True)]
    assert {t["name"] for t in r["targets"] if t["split"] == "test"} == {"hamiltonian_vs_plain",
                                                                         "paper_hamiltonian_vs_nn"}
    assert all(t["status"] in ("MET", "MISSED") for t in r["targets"] if t["split"] == "test")
    assert "one_step" in test["models"]["node"] and "one_step" not in test["models"]["nn"]
    # the model's own energy along its rollout: only the models that have one
    assert "learned_energy_drift" in test["models"]["physical"]["horizons"]["1s"]
    assert "learned_energy_drift" not in test["models"]["nn"]["horizons"]["1s"]
    floors = test["floors"]
    assert set(floors) == {"mujoco_implicitfast", "mujoco_perturbed_1e-06"}
    perturbed = floors["mujoco_perturbed_1e-06"]["horizons"]["1s"]["q_rmse"]["median"]
    assert 0 < perturbed < 1e-5 < test["models"]["nn"]["horizons"]["1s"]["q_rmse"]["median"]
    assert test["energy_mapping_mismatch"] < 1e-12
    truth_power = test["truth"]["horizons"]["1s"]["power_residual"]["median"]
    assert truth_power == pytest.approx(floors["mujoco_perturbed_1e-06"]["horizons"]["1s"]["power_residual"]["median"],
                                        rel=1e-2)
    md = (joint_runs / RESULTS_MD).read_text()
    assert "| MuJoCo (truth) |" in md and "## Targets" in md and "clipped" in md
    assert "](figures/test_energy_error.png)" in md


def test_finger_evaluation_writes_every_output(finger_runs, finger_results):
    r = finger_results
    _check_outputs(finger_runs, r)
    assert set(r["splits"]) == {"test", "test_ood"} and not r["protocol"]["paper"]
    assert all(s["trajectories"] == 3 for s in r["splits"].values())
    assert r["dataset"]["coordinates"][:2] == ["q_ind", "p_ind"]
    assert r["dataset"]["joints"] == ["mcp_abd", "mcp", "pip"]
    assert "accel" in r["models"] and r["models"]["accel"]["family"] == "plain"  # compared in (q, p) like all
    assert r["splits"]["test"]["models"]["accel"]["horizons"]["1s"]["p_rmse"]["median"] is not None
    entry = r["splits"]["test"]["models"]["physical"]["horizons"]["1s"]
    assert set(entry["q_rmse_joints"]) == {"mcp_abd", "mcp", "pip"}
    rows = r["identified"]["physical"]["parameters"]
    assert {x["element"] for x in rows if x["dependent"]} == {"pip", "dip", "couple_pip_dip"}
    assert any("not separately identifiable" in n for n in r["notes"])
    assert [t["status"] in ("MET", "MISSED") for t in r["targets"]] == [True, True]
    assert "| J (kg m^2) | dip |" in (finger_runs / RESULTS_MD).read_text()


# ----------------------------------------------------------------------------- bad input


def test_runs_of_two_datasets_are_rejected(joint_runs, finger_runs, tmp_path):
    mixed = tmp_path / "mixed"
    shutil.copytree(joint_runs / "nn", mixed / "nn")
    shutil.copytree(finger_runs / "node", mixed / "node")
    with pytest.raises(ValueError, match="trained on different datasets") as err:
        evaluate_runs(mixed)
    assert "\n" not in str(err.value)
    assert not (mixed / RESULTS_JSON).exists()


def test_bad_arguments_are_rejected(joint_runs, tmp_path):
    with pytest.raises(ValueError, match=r"unknown model folder\(s\) \['hnn'\]"):
        evaluate_runs(joint_runs, models=["nn", "hnn"])
    (tmp_path / "empty" / "nn").mkdir(parents=True)
    with pytest.raises(ValueError, match="no runs in .*empty"):
        evaluate_runs(tmp_path / "empty")
    with pytest.raises(ValueError, match="no model folders given"):
        evaluate_runs(joint_runs, models=[])
    with pytest.raises(ValueError, match="runs folder not found"):
        evaluate_runs(tmp_path / "absent")
    with pytest.raises(ValueError, match="horizons must be positive"):
        evaluate_runs(joint_runs, horizons_s=(1.0, 0.0))
    with pytest.raises(ValueError, match="splits must be among"):
        evaluate_runs(joint_runs, splits=("validation",))
    with pytest.raises(ValueError, match=r"unknown excitation kind\(s\) \['impulse'\]"):
        evaluate_runs(joint_runs, excitation=("impulse",))
    with pytest.raises(ValueError, match=r"split 'test' has no trajectories of excitation \['free'\]"):
        evaluate_runs(joint_runs, excitation=("free",))  # this tiny dataset's test split has no free response
    with pytest.raises(ValueError, match="max_trajectories must be a positive integer"):
        evaluate_runs(joint_runs, max_trajectories=0)


def test_a_changed_dataset_is_rejected(joint_h5, joint_runs, tmp_path):
    runs = tmp_path / "runs"
    shutil.copytree(joint_runs / "nn", runs / "nn")
    record = json.loads((runs / "nn" / "run.json").read_text())
    copy = tmp_path / "joint.h5"
    shutil.copy(joint_h5, copy)
    with open(copy, "ab") as f:
        f.write(b"\0")
    record["dataset"]["path"] = str(copy)
    (runs / "nn" / "run.json").write_text(json.dumps(record))
    with pytest.raises(ValueError, match="changed since training"):
        evaluate_runs(runs)


def test_models_subset_is_evaluated_alone(joint_runs, tmp_path):
    runs = tmp_path / "runs"
    for name in ("nn", "physical"):
        shutil.copytree(joint_runs / name, runs / name)
    r = evaluate_runs(runs, models=["physical"], horizons_s=(0.3,), splits=("test",), max_trajectories=2).to_dict()
    assert list(r["models"]) == ["physical"]
    assert r["figures"] and all((runs / f).is_file() for f in r["figures"])
    shutil.rmtree(runs / "figures")
    same = evaluate_runs(runs, models=["physical"], horizons_s=(0.3,), splits=("test",), max_trajectories=2,
                         figures=False).to_dict()  # as the benchmark's seed folders are judged: numbers only
    assert same["figures"] == [] and not (runs / "figures").exists()
    assert same["splits"] == r["splits"]
    assert r["targets"][0]["status"] == "NOT EVALUATED" and r["targets"][0]["reason"] == "no plain run"
    assert "ratio vs" not in (runs / RESULTS_MD).read_text()  # no plain model: no ratio column


def test_renaming_folders_changes_no_judged_target(joint_runs, finger_runs, tmp_path):
    # A paper-preset folder without "paper" in its name, and runs renamed at will: the same targets.
    renamed = tmp_path / "anything"
    for name, new in (("nn", "baseline"), ("node", "ode"), ("physical", "grey_box")):
        shutil.copytree(joint_runs / name, renamed / new)
    r = evaluate_runs(renamed, horizons_s=(0.5,), splits=("test",), max_trajectories=2).to_dict()
    assert {t["name"] for t in r["targets"]} == {"hamiltonian_vs_plain", "paper_hamiltonian_vs_nn"}
    paper = next(t for t in r["targets"] if t["name"] == "paper_hamiltonian_vs_nn" and t["split"] == "test")
    assert (paper["hamiltonian_model"], paper["reference_model"]) == ("grey_box", "baseline")
    # and runs without the preset in a folder named like the paper's are judged as the project's
    named = tmp_path / "joint_paper"
    shutil.copytree(finger_runs / "nn", named / "nn")
    shutil.copytree(finger_runs / "physical", named / "physical")
    r = evaluate_runs(named, horizons_s=(0.5,), splits=("test",), max_trajectories=2).to_dict()
    assert not r["protocol"]["paper"] and {t["name"] for t in r["targets"]} == {"hamiltonian_vs_plain"}


def test_readme_summary_and_results_cli(joint_runs, joint_results, tmp_path, capsys):
    from pipeline.cli.main import main

    summary = readme_summary(EvaluationResults.from_dict(joint_results))
    for model in joint_results["models"]:
        assert f"| {model} |" in summary
    assert all(t["name"] in summary for t in joint_results["targets"])
    from pipeline.cli.common import RESULTS_BLOCK

    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{RESULTS_BLOCK.begin}\nstale\n{RESULTS_BLOCK.end}\ntail\n")
    assert main(["results", str(joint_runs), "--readme", str(readme)]) == 0
    assert readme.read_text() == f"intro\n{RESULTS_BLOCK.begin}\n{summary}{RESULTS_BLOCK.end}\ntail\n"
    assert main(["results", str(tmp_path / "nothing")]) == 1
    assert "run python -m pipeline evaluate" in capsys.readouterr().err


def test_learned_energy_is_the_models_own_hamiltonian():
    from pipeline.learners import LearnerConfig, build
    from pipeline.runs.predictions import learned_energy

    model = build("physical", LearnerConfig(n=1, m=1, constant_g=True), dtype=torch.float64)
    model.set_physical_parameters(J=0.5, K=2.0, B=0.1, G=1.0)
    states = np.random.default_rng(0).normal(size=(2, 5, 2))
    states[1, 3] = np.nan  # a diverged state has no energy
    h = learned_energy(model, states, batch=3)
    expected = states[..., 1] ** 2 / (2 * 0.5) + 0.5 * 2.0 * states[..., 0] ** 2
    np.testing.assert_allclose(h[np.isfinite(h)], expected[np.isfinite(h)], rtol=1e-6)
    assert np.isnan(h[1, 3]) and np.isfinite(h).sum() == 9
