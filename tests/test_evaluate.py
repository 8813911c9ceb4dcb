"""Evaluation: metrics against hand-computed values, MuJoCo floors, the report and its figures, bad input."""

from __future__ import annotations

import json
import math
import shutil

import mujoco
import numpy as np
import pytest
import torch

from pipeline import dataset, load
from pipeline.evaluate import (
    FIGURES_DIR,
    RESULTS_JSON,
    RESULTS_MD,
    Mechanics,
    evaluate_runs,
    make_horizons,
    mujoco_floor,
    parameter_comparison,
    per_trajectory_errors,
    perturb,
    power_balance,
    relative_energy_error,
    results_markdown,
    select_trajectories,
    summarize,
    targets,
    with_integrator,
)
from pipeline.simulate import DataConfig
from pipeline.train import TrainConfig, coordinate_keys, train

FAST = dict(epochs=2, steps_per_epoch=10, batch_size=256, rollout_steps=0, val_trajectories=2, val_horizon_s=0.2,
            hidden=(16, 16))
RUNS = (("nn", False), ("node", False), ("structured", True))
SPLIT_FIGURES = ("trajectory", "phase_portrait", "phase_comparison", "energy", "error_boxes", "error_growth",
                 "energy_error")


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny nets; the machine is shared
    yield
    torch.set_num_threads(before)


def _train_runs(h5, runs_dir):
    for kind, physical in RUNS:
        name = f"{kind}_physical" if physical else kind
        train(TrainConfig(kind=kind, physical=physical, **FAST), h5, runs_dir / name)
    return runs_dir


@pytest.fixture(scope="module")
def joint_h5(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "joint.h5"
    return dataset.generate_file(path, load("joint"), DataConfig(trajectories=24, seconds=2.0, seed=1))


@pytest.fixture(scope="module")
def finger_h5(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "finger.h5"
    return dataset.generate_file(path, load("finger"), DataConfig(trajectories=24, seconds=1.0, seed=2))


@pytest.fixture(scope="module")
def joint_runs(joint_h5, tmp_path_factory):
    return _train_runs(joint_h5, tmp_path_factory.mktemp("runs") / "joint_paper")  # a paper-protocol name


@pytest.fixture(scope="module")
def finger_runs(finger_h5, tmp_path_factory):
    return _train_runs(finger_h5, tmp_path_factory.mktemp("runs") / "finger")


@pytest.fixture(scope="module")
def joint_results(joint_runs):
    return evaluate_runs(joint_runs, horizons_s=(0.5, 1.0), splits=("test",))


@pytest.fixture(scope="module")
def finger_results(finger_runs):
    return evaluate_runs(finger_runs, horizons_s=(0.2, 1.0, 20.0), max_trajectories=3)


# ----------------------------------------------------------------------------- pure metrics


def test_rmse_and_mae_match_hand_computed_values():
    truth = np.zeros((2, 2, 2))
    pred = np.array([[[1.0, 0.0], [1.0, 0.0]], [[3.0, 4.0], [0.0, 0.0]]])
    e = per_trajectory_errors(pred, truth)
    np.testing.assert_allclose(e["rmse"], [math.sqrt(0.5), 2.5])
    np.testing.assert_allclose(e["mae"], [0.5, 1.75])
    np.testing.assert_allclose(e["rmse_joints"], [[1.0, 0.0], [math.sqrt(4.5), math.sqrt(8.0)]])
    np.testing.assert_allclose(e["mae_joints"], [[1.0, 0.0], [1.5, 2.0]])
    pred[1, 1, 0] = np.nan  # a diverged trajectory is infinitely wrong, not missing
    assert math.isinf(per_trajectory_errors(pred, truth)["rmse"][1])


def test_summary_median_mean_and_interquartile_range():
    s = summarize(np.array([4.0, 1.0, 100.0, 3.0, 2.0]))
    assert (s["median"], s["mean"], s["q25"], s["q75"], s["iqr"]) == (3.0, 22.0, 2.0, 4.0, 2.0)
    assert (s["diverged"], s["n"]) == (0, 5)
    s = summarize(np.array([1.0, np.nan, 3.0]))
    assert s["median"] == 3.0 and s["diverged"] == 1 and math.isinf(s["mean"]) and math.isinf(s["q75"])
    with pytest.raises(ValueError, match="empty"):
        summarize(np.array([]))


def test_relative_energy_error_and_its_floor():
    h_true = np.array([[2.0, 1.0, 0.0]])
    h_pred = np.array([[2.0, 1.5, 0.001]])
    # the last instant divides by 1e-3 of the peak |H| = 2, not by zero
    np.testing.assert_allclose(relative_energy_error(h_pred, h_true), [[0.0, 0.5, 0.5]])
    assert np.all(relative_energy_error(h_true, h_true) == 0)
    assert math.isinf(relative_energy_error(np.array([[np.nan, 1.0]]), np.array([[1.0, 1.0]]))[0, 0])


def test_power_balance_is_exact_for_a_quadratic_energy():
    t = np.arange(6) * 0.1
    h = 3.0 * t**2  # central differences are exact for quadratics: dH/dt = 6 t
    residual, dhdt = power_balance(h[None], (6 * t + 1.0)[None], np.full((1, 6), 1.0), 0.1)
    np.testing.assert_allclose(dhdt[0], 6 * t[1:-1])
    np.testing.assert_allclose(residual, 0.0, atol=1e-12)


def test_horizons_are_clipped_and_targets_added():
    hs = make_horizons((1.0, 20.0), records=201, dt=0.01, extra=(5.0, 1.0))
    assert [(h.label, h.steps, h.clipped, h.for_targets) for h in hs] == [
        ("1s", 100, False, False), ("5s", 200, True, True), ("20s", 200, True, False)]
    assert hs[-1].seconds == pytest.approx(2.0)


def test_trajectory_selection_by_excitation():
    kinds = ["noise", "free", "chirp", "free_velocity", "free"]
    assert select_trajectories(kinds, None, None, "test").tolist() == [0, 1, 2, 3, 4]
    assert select_trajectories(kinds, ("free", "free_velocity"), None, "test").tolist() == [1, 3, 4]
    assert select_trajectories(kinds, ("free",), 1, "test").tolist() == [1]
    with pytest.raises(ValueError, match="no trajectories of excitation \\['steps'\\]"):
        select_trajectories(kinds, ("steps",), None, "test")


def _fake_results(values: dict[str, float | None], *, paper: bool) -> dict:
    kinds = {"nn": "nn", "node": "node", "phnn": "phnn"}
    models = {n: {"kind": kinds[n], "family": "plain" if n in ("nn", "node") else "hamiltonian"} for n in values}
    horizon = {"label": "5s", "seconds": 5.0, "clipped": False}
    split = {"horizons": [horizon], "models": {n: {"horizons": {"5s": {"q_rmse": {"median": v}}}}
                                               for n, v in values.items()}}
    return {"models": models, "protocol": {"paper": paper}, "splits": {"test": split}}


def test_targets_state_ratios_and_met_or_missed():
    met = targets(_fake_results({"nn": 0.4, "node": 0.2, "phnn": 0.1}, paper=False))
    assert met[0]["status"] == "MET" and met[0]["ratio"] == pytest.approx(0.5)
    assert (met[0]["hamiltonian_model"], met[0]["reference_model"]) == ("phnn", "node")
    assert met[1] == {**met[1], "split": "test_ood", "status": "NOT EVALUATED", "reason": "split not evaluated"}
    missed = targets(_fake_results({"nn": 0.1, "phnn": None}, paper=True))  # phnn diverged
    assert missed[0]["status"] == "MISSED" and missed[0]["ratio"] is None
    paper = [t for t in missed if t["name"] == "paper_hamiltonian_vs_nn" and t["split"] == "test"]
    assert paper[0]["status"] == "NOT EVALUATED" and paper[0]["reason"] == "horizon not evaluated"  # no 10 s
    assert targets(_fake_results({"nn": 0.1}, paper=False))[0]["reason"] == "no Hamiltonian run"


def test_energy_conservation_target_on_conservative_variants():
    def fake(hnn_error: float) -> dict:
        h = {"label": "400s", "seconds": 400.0, "requested_s": 400.0, "clipped": False}
        entry = lambda e: {"horizons": {"400s": {"energy_error": {"median": e}, "q_rmse": {"median": 1.0}}}}  # noqa: E731
        return {"dataset": {"model_name": "joint_conservative"}, "protocol": {"paper": False},
                "models": {"nn": {"kind": "nn", "family": "plain"}, "hnn": {"kind": "hnn", "family": "hamiltonian"}},
                "splits": {"test": {"horizons": [h], "models": {"nn": entry(0.3), "hnn": entry(hnn_error)}}}}

    assert {t["name"] for t in targets(fake(4e-4))} == {"hnn_energy_conservation"}
    met = [t for t in targets(fake(4e-4)) if t["name"] == "hnn_energy_conservation"]
    assert met == [{**met[0], "status": "MET", "energy_error": 4e-4, "plain_energy_error": {"nn": 0.3}}]
    missed = [t for t in targets(fake(2e-3)) if t["name"] == "hnn_energy_conservation"]
    assert missed[0]["status"] == "MISSED"


def test_true_parameters_give_zero_identification_error():
    mj = load("finger").mj
    from pipeline.models import couplings, joint_parameters

    joints = joint_parameters(mj)
    true = {"J": [j.inertia for j in joints], "K": [j.stiffness for j in joints], "B": [j.damping for j in joints],
            "k": [c.stiffness for c in couplings(mj)], "b": [c.damping for c in couplings(mj)]}
    a = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 0.7]])
    out = parameter_comparison(true, mj, ["mcp_abd", "mcp", "pip"], a)
    assert all(r["error_pct"] == 0 for r in out["parameters"])
    assert out["reduced"] == {"M": 0.0, "K": 0.0, "D": 0.0}
    dependent = {r["element"] for r in out["parameters"] if r["dependent"]}
    assert dependent == {"pip", "dip", "couple_pip_dip"}  # q_dip = 0.7 q_pip: only their combination
    with pytest.raises(ValueError, match="identified K has 1 values"):
        parameter_comparison({**true, "K": [1.0]}, mj, ["mcp_abd", "mcp", "pip"], a)


# ----------------------------------------------------------------------------- MuJoCo: energy and floors


@pytest.mark.parametrize("name", ["joint", "finger"])
def test_energy_of_the_truth_itself_is_zero_error(name, joint_h5, finger_h5):
    ds = dataset.Dataset({"joint": joint_h5, "finger": finger_h5}[name])
    qk, pk = coordinate_keys(ds, "auto")[:2]
    a = ds.read("test", [qk, pk, "ctrl", "energy_kinetic", "energy_potential"])
    mech = Mechanics(with_integrator(ds.model_xml), reduced=qk == "q_ind")
    truth = mech.motion(a[qk], a[pk], a["ctrl"])
    assert np.all(relative_energy_error(truth.total, mech.motion(a[qk], a[pk], a["ctrl"]).total) == 0)
    recorded = a["energy_kinetic"] + a["energy_potential"]
    # the (q, p) -> (qpos, qvel) map reproduces the simulated energy up to the soft equality's violation
    assert np.max(relative_energy_error(truth.total, recorded)) < (1e-12 if name == "joint" else 1e-3)
    residual, dhdt = power_balance(truth.total, truth.power_in, truth.power_out, ds.dt)
    # joint and tendon dampers and the actuators explain dH/dt (joint dampers alone leave ~6 % on the finger)
    assert np.sqrt(np.mean(residual**2)) < 0.02 * np.sqrt(np.mean(dhdt**2))


def test_diverged_states_give_nan_energy_not_an_error(joint_h5):
    ds = dataset.Dataset(joint_h5)
    mech = Mechanics(with_integrator(ds.model_xml), reduced=False)
    q = np.array([[[0.1], [np.nan], [1e12]]])
    m = mech.motion(q, np.zeros_like(q), np.zeros((1, 3, 1)))
    assert np.isfinite(m.total[0, 0]) and np.isnan(m.total[0, 1:]).all()


def test_mujoco_floor_against_itself_is_exactly_zero(finger_h5):
    ds = dataset.Dataset(finger_h5)
    a = ds.read("test", ["q", "qdot", "ctrl", "q_ind", "p_ind"])
    args = (ds.model_xml, a["q"][:, 0], a["qdot"][:, 0], a["ctrl"], int(ds.attrs["record_every"]), ("q_ind", "p_ind"))
    one, two = mujoco_floor(*args, threads=1), mujoco_floor(*args, threads=2)
    for k in range(2):
        errors = per_trajectory_errors(two[k], one[k])
        assert np.all(errors["rmse"] == 0) and np.all(errors["mae"] == 0)
        # the generator warm-started each rollout from its thread's previous one: rounding apart
        np.testing.assert_allclose(one[k], a[("q_ind", "p_ind")[k]], rtol=0, atol=1e-12)
    mj = with_integrator(ds.model_xml)
    q0, _ = perturb(mj, a["q"][:, 0], a["qdot"][:, 0], 1e-6)
    assert q0[0, 3] == pytest.approx(0.7 * q0[0, 2], abs=1e-15)  # the dependent joint follows the equality
    moved = mujoco_floor(*args, perturbation=1e-6)
    other = mujoco_floor(*args, integrator=mujoco.mjtIntegrator.mjINT_IMPLICITFAST)
    for q, bound in ((moved[0], 1e-4), (other[0], 1e-2)):
        rmse = per_trajectory_errors(q, a["q_ind"])["rmse"]
        assert 0 < rmse.max() < bound


# ----------------------------------------------------------------------------- the report


def _check_outputs(runs_dir, results):
    on_disk = json.loads((runs_dir / RESULTS_JSON).read_text())
    assert on_disk == results
    assert (runs_dir / RESULTS_MD).read_text() == results_markdown(on_disk)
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
    assert list(r["models"]) == ["nn", "node", "structured_physical"]
    assert r["protocol"]["paper"] and any("excitation filter" in n for n in r["notes"])
    test = r["splits"]["test"]
    assert [(h["label"], h["clipped"], h["for_targets"]) for h in test["horizons"]] == [
        ("0.5s", False, False), ("1s", False, False), ("5s", True, True), ("10s", True, True)]
    assert {t["name"] for t in r["targets"] if t["split"] == "test"} == {"hamiltonian_vs_plain",
                                                                         "paper_hamiltonian_vs_nn"}
    assert all(t["status"] in ("MET", "MISSED") for t in r["targets"] if t["split"] == "test")
    assert "one_step" in test["models"]["node"] and "one_step" not in test["models"]["nn"]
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
    entry = r["splits"]["test"]["models"]["structured_physical"]["horizons"]["1s"]
    assert set(entry["q_rmse_joints"]) == {"mcp_abd", "mcp", "pip"}
    rows = r["identified"]["structured_physical"]["parameters"]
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
    for name in ("nn", "structured_physical"):
        shutil.copytree(joint_runs / name, runs / name)
    r = evaluate_runs(runs, models=["structured_physical"], horizons_s=(0.3,), splits=("test",), max_trajectories=2)
    assert list(r["models"]) == ["structured_physical"]
    assert r["targets"][0]["status"] == "NOT EVALUATED" and r["targets"][0]["reason"] == "no plain run"
    assert "ratio vs" not in (runs / RESULTS_MD).read_text()  # no plain model: no ratio column


def test_readme_summary_and_results_cli(joint_runs, joint_results, tmp_path, capsys):
    from pipeline.cli import main
    from pipeline.evaluate import readme_summary

    summary = readme_summary(joint_results)
    for model in joint_results["models"]:
        assert f"| {model} |" in summary
    assert all(t["name"] in summary for t in joint_results["targets"])
    readme = tmp_path / "README.md"
    begin = "<!-- results:begin (python -m pipeline results --readme README.md RUNS...) -->"
    readme.write_text(f"intro\n{begin}\nstale\n<!-- results:end -->\ntail\n")
    assert main(["results", str(joint_runs), "--readme", str(readme)]) == 0
    assert readme.read_text() == f"intro\n{begin}\n{summary}<!-- results:end -->\ntail\n"
    assert main(["results", str(tmp_path / "nothing")]) == 2
    assert "run python -m pipeline evaluate" in capsys.readouterr().err
