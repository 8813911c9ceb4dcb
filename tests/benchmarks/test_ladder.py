"""The knowledge ladder end to end on tiny data: every condition, the fit in every seed folder, the cells,
the ratios and the targets as their numbers say."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pipeline.benchmarks import ladder
from pipeline.benchmarks.protocol import Protocol
from pipeline.evaluation.cache import ROLLOUTS_DIR
from pipeline.kinds import REGISTRY
from pipeline.records.ladder import load_ladder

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
    fit_budget = (("trajectories", 1), ("max_iters", 1), ("rollout_threads", 1))
    residual_budget = (("steps", 2), ("windows", 2), ("window_s", 0.1), ("validate_every", 2), ("rollout_threads", 1),
                       ("train_trajectories", 2), ("val_trajectories", 1))
    protocol = Protocol(learners=("accel", "sysid", "residual"), seeds=2, lr_factors=(1.0,), rollout_steps=2,
                        search_epochs=1, epochs=1, steps_per_epoch=2, patience=1, workers=1,
                        evaluate_kwargs=(("max_trajectories", 2),),
                        overrides=(("sysid", fit_budget), ("residual", residual_budget)))
    full = tmp_path / "benchmark"
    record = ladder.run_ladder(nominal, plant, MODELS / "finger.xml", tmp_path / "ladder", protocol, full=full)
    assert load_ladder(tmp_path / "ladder" / ladder.LADDER_JSON) == record
    # on exact labels the learners that take no prior are the benchmark's own folder, the others the ladder's
    assert (full / "finger" / "seed0" / "accel" / "run.json").is_file()
    assert not (full / "finger" / "seed0" / "sysid").exists()
    for cond in ladder.CONDITIONS:
        cells = record.cells[cond.name]["test"]
        assert set(cells) == set(REGISTRY)  # a cell for every registered kind, trained or not
        if cond.window_starts is not None:  # the ablation: the learners that take no prior, from the smoother
            assert cells["sysid"] is None and cells["residual"] is None and cells["accel"].ratio == 1.0
            run = json.loads((tmp_path / "ladder" / cond.name / "seed1" / "accel" / "run.json").read_text())
            free_column = ladder.free_column(cond, ladder.CONDITIONS)
            free = json.loads((tmp_path / "ladder" / free_column.name / "seed1" / "accel" / "run.json").read_text())
            assert (run["train_config"]["window_starts"], free["train_config"]["window_starts"]) == \
                ("smoothed", "free")
            assert run["train_config"]["observations"] == "q"
            assert run["train_config"]["lr"] == free["train_config"]["lr"]
            # trained at the setting its free column chose, not searched again
            assert not (tmp_path / "ladder" / cond.name / "search").exists()
            column = json.loads((tmp_path / "ladder" / cond.name / "results.json").read_text())
            chosen = json.loads((tmp_path / "ladder" / free_column.name / "results.json").read_text())
            assert column["protocol"]["settings"] == {"accel": chosen["models"]["accel"]["setting"]}
            continue
        if cond.declared is not None:  # the plant's slack declared: sysid alone
            assert cells["accel"] is None and cells["residual"] is None and cells["sysid"].median > 0
            fit = json.loads((tmp_path / "ladder" / cond.name / "seed0" / "sysid" / "run.json").read_text())
            assert fit["train_config"]["slack"] == ["flexor", "extensor"]
            assert {p["element"] for p in fit["fit"]["parameters"]} >= {"tendon"}
            continue
        for seed in range(2):
            assert (tmp_path / "ladder" / cond.name / f"seed{seed}" / "sysid" / "run.json").is_file()
        if cond.observations == "q":  # rolled out once each: the floors, the one fit, each seed's other runs
            assert len(list((tmp_path / "ladder" / cond.name / ROLLOUTS_DIR).glob("*.npz"))) == 1 + 1 + 2 + 2
        assert [k for k, c in cells.items() if c is not None] == list(protocol.learners)  # the trained ones only
        assert cells["nn"] is None  # not trained here: an empty cell, not a number
        accel, residual, sysid = cells["accel"], cells["residual"], cells["sysid"]
        assert accel.ratio == pytest.approx(1.0)  # the only plain learner is its own reference
        assert residual.ratio == pytest.approx(residual.median / accel.median)
        assert sysid.min == sysid.max == sysid.median  # one deterministic fit in every seed folder
        assert residual.min <= residual.median <= residual.max
    # the residual starts from the fit of its own condition, not from the nominal MJCF
    residual_run = json.loads((tmp_path / "ladder" / "q_plant" / "seed1" / "residual" / "run.json").read_text())
    assert residual_run["train_config"]["prior"] == str(tmp_path / "ladder" / "q_plant" / "seed0" / "sysid")
    floors = record.floors
    assert floors["exact_nominal"]["test"] is None and floors["q_nominal"]["test"] > 0  # only from estimates
    by_name = {(t.name, t.split): t for t in record.targets}
    assert not [t for t in record.targets if "smoothed" in t.name]  # the residual's targets are on its columns
    t = by_name[("declared_slack_vs_floor", "test")]
    assert t.value == pytest.approx(record.cells["q_plant_slack"]["test"]["sysid"].median / floors["q_plant"]["test"])
    t = by_name[("sysid_vs_floor", "test")]
    assert t.value == pytest.approx(record.cells["q_nominal"]["test"]["sysid"].median / floors["q_nominal"]["test"])
    assert t.status == ("MET" if t.value <= 3 else "MISSED")
    assert by_name[("q_only_vs_exact nn", "test")].status == "NOT EVALUATED"  # no number: never called met
    block = ladder.ladder_block(record)
    assert "| the nominal MJCF | sysid |" in block and "noisy q only, the plant" in block
    assert "window starts" not in block and "window starts" not in ladder.conclusion_block(record)  # its own block
    assert ladder.targets_block(record).count("\n") == len(record.targets)
    ablation = ladder.ablation_block(record).splitlines()
    assert ablation[0] == ("| learner | nominal model, test | nominal model, test_ood | the plant, test | "
                           "the plant, test_ood |")
    free, smoothed = (record.cell(c, "test", "accel") for c in ("q_nominal", "q_nominal_smoothed"))
    assert ablation[2].startswith(f"| accel | {free.median:.3g} / {smoothed.median:.3g} "
                                  f"({free.median / smoothed.median:.2g}x) |")
    assert not [line for line in ablation if line.startswith(("| sysid", "| residual"))]  # no windows to ablate
    assert record.seconds.resumed is False and "(resumed" not in block
    again = ladder.run_ladder(nominal, plant, MODELS / "finger.xml", tmp_path / "ladder", protocol, full=full)
    assert again.cells == record.cells and again.seconds.resumed  # nothing trained again, and its time says so
    assert "(resumed: the time of its last command" in ladder.ladder_block(again)


def test_a_ladder_record_of_the_first_schema_reads_with_its_targets_as_targets(tmp_path):
    """The record docs/ladder/ladder.json was first written in: its own verdicts become Target's."""
    docs = json.loads((MODELS.parent / "docs" / "ladder" / "ladder.json").read_text())
    old = {k: v for k, v in docs.items() if k != "schema_version"}
    old["targets"] = [{"name": "sysid_vs_floor (test)", "what": "w", "value": 1.1, "threshold": 3.0, "status": "MET"},
                      {"name": "residual_vs_sysid (test)", "what": "w", "value": None, "threshold": 0.5,
                       "status": "DIVERGED"},
                      {"name": "q_only_vs_exact nn (test)", "what": "w", "value": None, "threshold": 2.0,
                       "status": "NOT RUN"}]
    (tmp_path / "old.json").write_text(json.dumps(old))
    record = load_ladder(tmp_path / "old.json")
    assert [(t.name, t.split, t.status) for t in record.targets] == [
        ("sysid_vs_floor", "test", "MET"), ("residual_vs_sysid", "test", "MISSED"),
        ("q_only_vs_exact nn", "test", "NOT EVALUATED")]
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(ValueError, match="not a ladder record"):
        load_ladder(tmp_path / "bad.json")


def test_on_exact_labels_a_ladder_of_prior_taking_kinds_alone_trains_nothing_in_the_benchmarks_folder(
        observed_pair, tmp_path):
    nominal, _ = observed_pair
    protocol = Protocol(learners=("sysid",), seeds=2, lr_factors=(1.0,), rollout_steps=2, search_epochs=1, epochs=1,
                        steps_per_epoch=2, patience=1, workers=1, prior=str(MODELS / "finger.xml"),
                        overrides=(("sysid", (("trajectories", 1), ("max_iters", 1), ("rollout_threads", 1))),))
    out = ladder.run_condition(ladder.CONDITIONS[0], nominal, tmp_path / "exact", protocol,
                               full=tmp_path / "benchmark", progress=lambda _: None)
    assert [list(r.models) for r in out] == [["sysid"]] and not (tmp_path / "benchmark").exists()
    fit = json.loads((tmp_path / "exact" / "seed1" / "sysid" / "run.json").read_text())
    assert fit["train_config"]["observations"] == "exact"  # the column's own observations


def test_a_cell_with_a_diverged_seed_shows_it_at_its_ranges_end():
    from pipeline.records.ladder import Cell

    assert ladder._number(Cell(median=1.28, min=0.2, max=None, ratio=2.0)) == "1.28 [0.2, diverged] 2x"
    assert ladder._number(Cell(median=None, min=0.3, max=None, ratio=None)) == "diverged"
    assert ladder._number(None) == "-"
