"""The knowledge ladder end to end on tiny data: every condition, the fit in every seed folder, the cells,
the ratios and the targets as their numbers say."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pipeline.benchmarks import ladder
from pipeline.benchmarks.protocol import Protocol
from pipeline.training.sysid import SysidConfig

MODELS = Path(__file__).resolve().parents[2] / "models"


@pytest.fixture(scope="module")
def observed_pair(tmp_path_factory):
    """The nominal finger and its plant, each 12 trajectories of 1 s seen through 1 mrad encoders."""
    from pipeline import load
    from pipeline.data.generate import generate_file
    from pipeline.sim.plan import DataConfig

    root = tmp_path_factory.mktemp("ladder")
    made = {}
    for name in ("finger", "finger_plant"):
        made[name] = generate_file(root / f"{name}.h5", load(name), DataConfig(trajectories=12, seconds=1.0, seed=7,
                                                                              noise=(("q", 1e-3),)))
    return made["finger"], made["finger_plant"]


def test_the_ladder_runs_every_condition_and_judges_its_targets(observed_pair, tmp_path):
    nominal, plant = observed_pair
    protocol = Protocol(learners=("accel", "residual"), seeds=2, lr_factors=(1.0,), rollout_steps=2, search_epochs=1,
                        epochs=1, steps_per_epoch=2, patience=1, workers=1)
    sysid_cfg = SysidConfig(trajectories=1, max_iters=1, threads=1)
    record = ladder.run_ladder(nominal, plant, MODELS / "finger.xml", tmp_path, protocol, sysid_cfg)
    assert json.loads((tmp_path / ladder.LADDER_JSON).read_text())["targets"] == record["targets"]
    for cond in ladder.CONDITIONS:
        for seed in range(2):
            assert (tmp_path / cond.name / f"seed{seed}" / "sysid" / "run.json").is_file()
        cells = record["cells"][cond.name]["test"]
        assert set(cells) == set(ladder.KINDS)
        assert cells["nn"] is None  # not trained here: an empty cell, not a number
        accel, residual, sysid = cells["accel"], cells["residual"], cells["sysid"]
        assert accel["ratio"] == pytest.approx(1.0)  # the only plain learner is its own reference
        assert residual["ratio"] == pytest.approx(residual["median"] / accel["median"])
        assert sysid["min"] == sysid["max"] == sysid["median"]  # one deterministic fit in every seed folder
        assert residual["min"] <= residual["median"] <= residual["max"]
    floors = record["floors"]
    assert floors["exact_nominal"]["test"] is None and floors["q_nominal"]["test"] > 0  # only from estimates
    by_name = {t["name"]: t for t in record["targets"]}
    t = by_name["sysid_vs_floor (test)"]
    assert t["value"] == pytest.approx(record["cells"]["q_nominal"]["test"]["sysid"]["median"]
                                       / floors["q_nominal"]["test"])
    assert t["status"] == ("MET" if t["value"] <= 3 else "MISSED")
    assert by_name["q_only_vs_exact nn (test)"]["status"] == "NOT RUN"  # no number: never called met
    block = ladder.ladder_block(record)
    assert "| the nominal MJCF | sysid |" in block and "noisy q only, the plant" in block
    assert ladder.targets_block(record).count("\n") == len(record["targets"])
