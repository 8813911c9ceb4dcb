"""Every option is declared once, on its config's field, and every flag made from it reaches the run."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from helpers import slack_joint
from pipeline.benchmarks.protocol import Protocol
from pipeline.cli.common import given
from pipeline.cli.main import build_parser, main
from pipeline.data.dataset import Dataset
from pipeline.records.run import RUN_JSON
from pipeline.sim.plan import DataConfig
from pipeline.training.config import TrainConfig
from pipeline.training.sysid import SysidConfig

MODELS = Path(__file__).resolve().parents[2] / "models"


def _flag(name: str, value) -> list[str]:
    flag = "--" + name.replace("_", "-")
    if value is True:
        return [flag]
    if value is False:
        return ["--no-" + name.replace("_", "-")]
    if isinstance(value, list | tuple):
        return [flag, ",".join(str(v) for v in value)]
    return [flag, str(value)]


def _cli_fields(cls) -> set[str]:
    return {f.name for f in dataclasses.fields(cls) if f.metadata.get("cli")}


# Two runs between them set every flag of pipeline train to a value other than its default: the
# physical model (trained on the joint's paper table, which only momentum-state kinds read), and
# hnn for the options only the Hamiltonian kinds have. The values as run.json must hold them.
PHYSICAL = {
    "epochs": 2, "steps_per_epoch": 3, "batch_size": 64, "lr": 0.01, "lr_final": 0.001, "weight_decay": 1e-05,
    "hidden": [16, 8], "activation": "softplus", "loss": "derivative", "rollout_steps": 4, "rollout_start": 2,
    "rollout_grow_every": 3, "rollout_weight": 0.5, "rollout_batch": 8, "rollout_every": 2, "coordinates": "full",
    "constant_g": True, "init": "least_squares", "constant_force": False, "hold": ["J", "K"],
    "integrator": "midpoint", "grad_clip": 5.0, "patience": 3, "stop": "plateau", "smoothing": 0.5,
    "min_improvement": 0.05, "val_horizon_s": 0.2, "val_trajectories": 2, "val_every": 2, "tensorboard": True,
    "paper_table": True, "seed": 3, "device": "cpu", "dtype": "float64", "threads": 2, "divergence_factor": 100000.0,
}
HNN = {"epochs": 1, "steps_per_epoch": 2, "quadratic_init": False, "separable": False, "val_trajectories": 2,
       "train_trajectories": 5}
OBSERVED = {"epochs": 1, "steps_per_epoch": 2, "rollout_steps": 3, "val_trajectories": 1, "observations": "q",
            "window_starts": "free", "continuity_weight": 0.5, "start_lr": 0.01}
RESIDUAL = {"steps": 2, "windows": 3, "window_s": 0.1, "output_scale": 0.05, "validate_every": 1}  # --residual-*
# The options residual shares with the torch learners and every kind, each set to a value other than its default.
RESIDUAL_SHARED = {"lr": 0.01, "hidden": [16, 8], "activation": "softplus", "grad_clip": 5.0, "threads": 2,
                   "rollout_threads": 1, "val_trajectories": 1, "val_horizon_s": 0.5, "seed": 2,
                   "train_trajectories": 5, "window_starts": "smoothed", "continuity_weight": 0.5, "start_lr": 0.01,
                   "observations": "q", "prior": "PRIOR"}
SYSID = {"trajectories": 1, "split": "val", "max_iters": 1, "bound_factor": 3.0, "gains": False, "window": 5,
         "slack": ["cord"], "slack_stiffness": 500.0, "friction": ["hinge"], "friction_max": 0.05,
         "friction_start": 0.002, "transmission": ["torque"],
         "prior": "PRIOR"}  # on the corded hinge (helpers.slack_joint); PRIOR: the test's own file


@pytest.fixture(scope="module")
def observed_joint(tmp_path_factory):
    from pipeline import load
    from pipeline.data.generate import generate_file

    return generate_file(tmp_path_factory.mktemp("observed") / "joint.h5", load("joint"),
                         DataConfig(trajectories=8, seconds=1.0, seed=5, noise=(("q", 1e-3),)))


def _options(cls) -> set[str]:
    """Every option some kind configured by ``cls`` takes."""
    from pipeline.kinds import REGISTRY

    return set().union(*(REGISTRY[k].option_names() for k in REGISTRY.where(lambda k: k.options is cls)))


def test_every_train_flag_reaches_run_json(joint_h5, observed_joint, tmp_path):
    assert set(PHYSICAL) | set(HNN) | set(OBSERVED) == _options(TrainConfig), \
        "an option of the torch learners is missing from this test"
    for kind, values, data in (("physical", PHYSICAL, joint_h5), ("hnn", HNN, joint_h5),
                               ("node", OBSERVED, observed_joint)):
        defaults = TrainConfig(kind=kind).to_dict()
        changed = {k for k, v in values.items() if v != defaults[k]}
        assert changed == set(values) - {"device"}, f"{kind}: {set(values) - changed} are their defaults"
        argv = ["train", "--data", str(data), "--learner", kind, "--out", str(tmp_path / kind), "--quiet"]
        assert main(argv + [a for k, v in values.items() for a in _flag(k, v)]) == 0
        recorded = json.loads((tmp_path / kind / RUN_JSON).read_text())["train_config"]
        assert {k: recorded[k] for k in values} == values
        assert recorded["kind"] == kind


def test_every_residual_flag_reaches_run_json(observed_joint, tmp_path):
    from pipeline.training.residual import ResidualConfig

    assert set(RESIDUAL) | set(RESIDUAL_SHARED) == _options(ResidualConfig), \
        "a residual option is missing from this test"
    defaults = ResidualConfig().to_dict()
    assert all(v != defaults[k] for k, v in {**RESIDUAL, **RESIDUAL_SHARED}.items())
    shared = {**RESIDUAL_SHARED, "prior": str(MODELS / "joint.xml")}
    argv = ["train", "--data", str(observed_joint), "--learner", "residual", "--out", str(tmp_path / "residual"),
            "--quiet"] + [a for k, v in shared.items() for a in _flag(k, v)]
    assert main(argv + [a for k, v in RESIDUAL.items() for a in _flag("residual_" + k, v)]) == 0
    recorded = json.loads((tmp_path / "residual" / RUN_JSON).read_text())["train_config"]
    assert {k: recorded[k] for k in {**RESIDUAL, **shared}} == {**RESIDUAL, **shared}
    assert recorded["kind"] == "residual"


def test_every_sysid_flag_reaches_run_json(noisy_slack_joint, tmp_path):
    from pipeline.training.sysid import SysidConfig

    assert set(SYSID) | {"observations", "rollout_threads", "val_trajectories", "val_horizon_s"} == \
        _options(SysidConfig), "a sysid option is missing from this test"
    defaults = dataclasses.asdict(SysidConfig())
    assert all(v != defaults[k] for k, v in SYSID.items())
    flags = {"trajectories": "sysid-trajectories", "split": "sysid-split", "max_iters": "sysid-iters",
             "bound_factor": "sysid-bound-factor", "gains": "sysid-gains", "window": "sysid-window", "prior": "prior",
             **{k: "sysid-" + k.replace("_", "-") for k in ("slack", "slack_stiffness", "friction", "friction_max",
                                                             "friction_start", "transmission")}}
    prior = tmp_path / "prior.xml"  # the cord without its spring: slack is declared where the prior has none
    prior.write_text(slack_joint(stiffness=0.0, springlength=None))
    values = {**SYSID, "prior": str(prior)}
    argv = ["train", "--data", str(noisy_slack_joint), "--learner", "sysid", "--out", str(tmp_path / "sysid"),
            "--quiet", "--observations", "exact", "--rollout-threads", "1", "--val-trajectories", "2",
            "--val-horizon-s", "0.5"]
    assert main(argv + [a for k, v in values.items() for a in _flag(flags[k], v)]) == 0
    recorded = json.loads((tmp_path / "sysid" / RUN_JSON).read_text())["train_config"]
    assert {k: recorded[k] for k in values} == values
    assert (recorded["observations"], recorded["rollout_threads"], recorded["kind"]) == ("exact", 1, "sysid")
    assert (recorded["val_trajectories"], recorded["val_horizon_s"]) == (2, 0.5)


def test_the_physical_learners_default_start_falls_back_where_least_squares_cannot_fit(tmp_path, capsys, fast):
    from pipeline import load
    from pipeline.data.generate import generate_file

    forced = generate_file(tmp_path / "forced.h5", load("joint"),
                           DataConfig(trajectories=8, seconds=1.0, mix=(("noise", 1.0),), seed=4))
    argv = ["train", "--data", str(forced), "--learner", "physical", "--epochs", "1", "--steps-per-epoch", "2",
            "--val-trajectories", "1", "--quiet"]
    assert main([*argv, "--out", str(tmp_path / "auto")]) == 0
    out = capsys.readouterr().out
    assert "--init auto: the least-squares start needs at least 100 unforced samples" in out
    run = json.loads((tmp_path / "auto" / RUN_JSON).read_text())
    assert run["train_config"]["init"] == "auto" and run["train_config"]["hold"] == ["J", "K", "B", "k", "b"]
    assert run["start"]["init"] == "random" and run["start"]["hold"] == [] and "has 0" in run["start"]["reason"]
    assert "physical_init" not in run["learner_config"] or run["learner_config"]["physical_init"] == {}
    assert main([*argv, "--out", str(tmp_path / "asked"), "--init", "least_squares"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: the least-squares start needs") and err.count("\n") == 1
    assert not (tmp_path / "asked").exists()


def test_the_default_start_is_least_squares_where_the_data_allows(joint_h5, tmp_path):
    argv = ["train", "--data", str(joint_h5), "--learner", "physical", "--epochs", "1", "--steps-per-epoch", "2",
            "--val-trajectories", "1", "--quiet", "--out", str(tmp_path / "r")]
    assert main(argv) == 0
    run = json.loads((tmp_path / "r" / RUN_JSON).read_text())
    assert run["start"] == {"init": "least_squares", "hold": ["J", "K", "B", "k", "b"], "reason": None}
    assert set(run["learner_config"]["physical_init"]) == {"J", "K", "B", "f"}


def test_every_data_flag_reaches_the_files_config(tmp_path):
    values = {"trajectories": 5, "seconds": 0.3, "record_every": 5, "seed": 7, "mix": "free=0.5,noise=0.5",
              "split": "0.6,0.2,0.2", "ood_fraction": 0.4, "train_amplitude": "0.1,0.5", "train_band_hz": "0.5,1.5",
              "ood_amplitude": "0.5,0.8", "ood_band_hz": "1.5,3", "rollout_threads": 1, "noise": "q=0.002,ctrl=0.5",
              "encoder_resolution": 0.001}
    expected = DataConfig(trajectories=5, seconds=0.3, record_every=5, seed=7, mix=(("free", 0.5), ("noise", 0.5)),
                          split_fractions=(0.6, 0.2, 0.2), ood_fraction=0.4, train_amplitude=(0.1, 0.5),
                          train_band_hz=(0.5, 1.5), ood_amplitude=(0.5, 0.8), ood_band_hz=(1.5, 3.0), threads=1,
                          noise=(("q", 0.002), ("ctrl", 0.5)), encoder_resolution=0.001)
    assert len(values) == len(_cli_fields(DataConfig)), "a DataConfig field is missing from this test"
    for f in dataclasses.fields(DataConfig):
        if f.metadata.get("cli"):
            assert getattr(expected, f.name) != f.default, f"{f.name} is its default here"
    out = tmp_path / "d.h5"
    assert main(["data", "--model", "joint", "--out", str(out), "--quiet",
                 *[a for k, v in values.items() for a in (f"--{k.replace('_', '-')}", str(v))]]) == 0
    with Dataset(out) as ds:
        assert ds.config == expected


def test_every_benchmark_flag_reaches_the_protocol():
    args = build_parser().parse_args(["benchmark", "--data", "x.h5", "--out", "b", "--learners", "nn,hnn",
                                      "--seeds", "2", "--lr-factors", "0.5,2", "--rollout-steps", "4",
                                      "--search-epochs", "3", "--epochs", "5", "--steps-per-epoch", "7",
                                      "--patience", "2", "--horizons", "1,2", "--workers", "1",
                                      "--judged-on", "vs_plain,identified", "--train-trajectories", "3",
                                      "--observations", "q", "--prior", "models/finger.xml",
                                      "--search", "halving", "--halving-min-epochs", "1"])
    protocol = Protocol(**given(args, Protocol))
    assert protocol == Protocol(learners=("nn", "hnn"), seeds=2, lr_factors=(0.5, 2.0), rollout_steps=4,
                                search_epochs=3, epochs=5, steps_per_epoch=7, patience=2, horizons_s=(1.0, 2.0),
                                workers=1, judged_on=("vs_plain", "identified"), train_trajectories=3,
                                observations="q", prior="models/finger.xml", search="halving", halving_min_epochs=1)
    assert set(given(args, Protocol)) == _cli_fields(Protocol)


@pytest.mark.parametrize("stage, cls", [("data", DataConfig), ("train", TrainConfig), ("benchmark", Protocol),
                                        ("train", SysidConfig), ("ladder", Protocol)])
def test_every_flag_made_from_a_field_has_its_help_and_default(stage, cls, capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args([stage, "--help"])
    text = "".join(capsys.readouterr().out.split())  # argparse wraps long words too
    for f in dataclasses.fields(cls):
        if f.metadata.get("cli"):
            flag = "--" + (f.metadata["flag"] or f.name.replace("_", "-"))
            assert flag in text and "".join(f.metadata["help"].split()) in text, flag
