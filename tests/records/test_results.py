"""results.json as records: exact round trips of real outputs, attribute access, non-finite numbers as
None, and files of schema version 1 read as they were judged."""

from __future__ import annotations

import copy
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from pipeline import load as load_model
from pipeline.benchmarks.benchmark import aggregate, run_dataset
from pipeline.benchmarks.protocol import Protocol
from pipeline.benchmarks.search import Searched
from pipeline.data.generate import generate_file, prepare
from pipeline.evaluation.evaluate import evaluate_runs
from pipeline.evaluation.report import RESULTS_JSON, benchmark_summary, results_markdown
from pipeline.evaluation.targets import benchmark_targets
from pipeline.records import results
from pipeline.records.results import (
    BenchmarkResults,
    EvaluationResults,
    Horizon,
    Source,
    Spread,
    Summary,
    Target,
)
from pipeline.records.run import read_run
from pipeline.training.train import config, train

# Written by the code of schema 1: a tiny evaluation of nn and physical runs on the
# joint, and a tiny benchmark of a dataset named hand; stored without the indentation.
DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="module")
def evaluated(joint_h5, tmp_path_factory, fast):
    """Two evaluated folders: the damped joint (plain, physical, Hamiltonian) and its conservative variant."""
    root = tmp_path_factory.mktemp("results")
    short = {**fast, "epochs": 1}
    for kind in ("nn", "node", "hnn", "physical"):
        train(config(kind, **short), joint_h5, root / "joint" / kind)
    conservative = generate_file(root / "joint_conservative.h5", *prepare(
        load_model("joint"), conservative_protocol=True, trajectories=12, seconds=2.0, seed=5))
    for kind in ("nn", "hnn"):
        train(config(kind, **short), conservative, root / "joint_conservative" / kind)
    # numbers only on the damped joint (its figures are the evaluation tests'), figures on the conservative set
    evaluate_runs(root / "joint", horizons_s=(0.5, 1.0), max_trajectories=2, figures=False)
    evaluate_runs(root / "joint_conservative", horizons_s=(0.5,), max_trajectories=2)
    return {name: root / name / RESULTS_JSON for name in ("joint", "joint_conservative")}


@pytest.fixture(scope="module")
def benchmarked(joint_h5, tmp_path_factory):
    out = tmp_path_factory.mktemp("benchmark") / "joint"
    protocol = Protocol(learners=("nn", "hnn", "physical"), seeds=2, lr_factors=(1.0,), rollout_steps=0,
                        search_epochs=1, epochs=1, steps_per_epoch=3, patience=1, horizons_s=(0.5,),
                        evaluate_kwargs=(("max_trajectories", 1),), workers=1, judged_on=("vs_plain", "identified"))
    returned = run_dataset(joint_h5, out, protocol)
    return out / RESULTS_JSON, protocol, returned


def _exact_round_trip(path: Path, tmp_path: Path):
    d = json.loads(path.read_text())
    record = results.from_dict(d)
    assert record.to_dict() == d
    assert results.load(path) == record
    record.write(tmp_path / "again.json")
    assert (tmp_path / "again.json").read_text() == path.read_text()  # the same file, byte for byte
    return record


@pytest.mark.parametrize("name", ["joint", "joint_conservative"])
def test_an_evaluation_reads_back_exactly(evaluated, name, tmp_path):
    record = _exact_round_trip(evaluated[name], tmp_path)
    assert isinstance(record, EvaluationResults) and record.schema_version == results.EVALUATION_SCHEMA


def test_a_benchmark_reads_back_exactly(benchmarked, tmp_path):
    path, _, returned = benchmarked
    record = _exact_round_trip(path, tmp_path)
    assert isinstance(record, BenchmarkResults) and record.to_dict() == returned.to_dict()
    for seed in record.seed_results:
        _exact_round_trip(Path(seed), tmp_path)


def test_an_evaluation_is_read_through_attributes(evaluated):
    d = json.loads(evaluated["joint"].read_text())
    r = results.load(evaluated["joint"])
    assert list(r.splits) == ["test", "test_ood"] and set(r.models) == {"nn", "node", "hnn", "physical"}
    for split, rec in r.splits.items():
        assert all(isinstance(h, Horizon) for h in rec.horizons)
        assert [h.label for h in rec.horizons] == [h["label"] for h in d["splits"][split]["horizons"]]
        for name, source in {**rec.models, **rec.floors}.items():
            assert isinstance(source, Source)
            for label, m in source.horizons.items():
                raw = d["splits"][split]["models" if name in rec.models else "floors"][name]["horizons"][label]
                assert isinstance(m.q_rmse, Summary) and m.q_rmse.median == raw["q_rmse"]["median"]
                assert m.p_mae_joints.keys() == raw["p_mae_joints"].keys()
                if m.q_rmse.diverged == 0:
                    assert m.q_rmse.q25 <= m.q_rmse.median <= m.q_rmse.q75
                    assert m.q_rmse.iqr == pytest.approx(m.q_rmse.q75 - m.q_rmse.q25)
                assert (m.learned_energy_drift is None) == ("learned_energy_drift" not in raw)
                assert (m.power_residual is None) == ("power_residual" not in raw)
        # the metrics that do not apply are None, not zero
        assert rec.models["nn"].one_step is None and rec.models["node"].one_step is not None
        assert rec.models["nn"].horizons["1s"].learned_energy_drift is None
        assert rec.models["hnn"].horizons["1s"].learned_energy_drift is not None
        assert set(rec.growth.q_rmse) == set(rec.models) | set(rec.floors)
        assert len(rec.energy_error_series.seconds) == len(next(iter(rec.energy_error_series.median.values())))
    assert r.models["physical"].family == "physical" and r.models["hnn"].family == "hamiltonian"
    rows = r.identified["physical"].parameters
    assert r.identified["physical"].worst_separable_pct == max(abs(x.error_pct) for x in rows
                                                               if x.error_pct is not None and not x.dependent)
    assert all(isinstance(t, Target) for t in r.targets)
    assert [t.status for t in r.targets] == [t["status"] for t in d["targets"]]
    assert [t.value for t in r.targets if t.reason is None] == [t["ratio"] for t in d["targets"] if "ratio" in t]


def test_a_conservative_evaluation_records_its_energy_target(evaluated):
    r = results.load(evaluated["joint_conservative"])
    assert r.protocol.conservative and {t.name for t in r.targets} == {"hnn_energy_conservation"}
    for t in r.targets:
        split = r.splits[t.split]
        longest = max(split.horizons, key=lambda h: h.seconds)
        assert t.measure == "energy_error"
        assert t.value == split.models["hnn"].horizons[longest.label].energy_error.median
        assert t.details["learned_energy_drift"] == split.models["hnn"].horizons[longest.label] \
            .learned_energy_drift.median


def test_a_benchmark_is_read_through_attributes(benchmarked):
    path, protocol, _ = benchmarked
    r = results.load(path)
    assert r.protocol.judged_on == protocol.judged_on == ("vs_plain", "identified")
    assert r.protocol.to_dict() == json.loads(json.dumps(protocol.to_dict()))
    seeds = [results.load(Path(p)) for p in r.seed_results]
    assert len(seeds) == protocol.seeds and r.splits == tuple(seeds[0].splits)
    for kind, m in r.models.items():
        assert len(m.steps) == len(m.seconds) == len(m.stopped) == protocol.seeds and m.setting in m.search
        for split in r.splits:
            for label in r.horizons:
                spread = m.q_rmse[split][label]
                assert isinstance(spread, Spread)
                per_seed = [e.splits[split].models[kind].horizons[label].q_rmse.median for e in seeds]
                assert spread.values == tuple(per_seed) and spread.median == np.median(per_seed)
                assert spread.min == min(per_seed) and spread.max == max(per_seed)
    assert r.models["nn"].learned_energy_drift is None and r.models["hnn"].learned_energy_drift is not None
    assert r.models["physical"].identified_worst_pct.values == tuple(
        e.identified["physical"].worst_separable_pct for e in seeds)
    assert r.models["nn"].identified_worst_pct is None
    # judged on the recorded sets: this dataset is called joint, and is judged as the finger and hand were
    assert {t.name for t in benchmark_targets([r])} == {"structured_vs_plain", "phnn_vs_plain", "physical_vs_plain",
                                                        "physical_identified"}


def test_a_diverged_seed_is_null_in_the_benchmark_not_an_error(evaluated, tmp_path):
    seed = json.loads(evaluated["joint"].read_text())
    diverged = copy.deepcopy(seed)
    diverged["splits"]["test"]["models"]["nn"]["horizons"]["5s"]["q_rmse"].update(median=None, diverged=2)
    run = read_run(evaluated["joint"].parent / "nn")
    searched = {"nn": Searched(chosen="lr1x_roll0", candidates={"lr1x_roll0": None}, seconds={})}
    record = aggregate("x", Protocol(learners=("nn",)), searched, {"nn": [run, run]},
                       [EvaluationResults.from_dict(seed), EvaluationResults.from_dict(diverged)], 1.0)
    spread = record.models["nn"].q_rmse["test"]["5s"]
    finite = seed["splits"]["test"]["models"]["nn"]["horizons"]["5s"]["q_rmse"]["median"]
    assert spread == Spread(values=(finite, None), median=None, min=finite, max=None, diverged=1, n_finite=1)
    record.write(tmp_path / RESULTS_JSON)
    assert json.loads((tmp_path / RESULTS_JSON).read_text())["models"]["nn"]["q_rmse"]["test"]["5s"]["max"] is None
    assert results.load(tmp_path / RESULTS_JSON) == record
    row = next(line for line in benchmark_summary(record).splitlines() if line.startswith("| nn |"))
    assert row.split(" | ")[5:8] == [f"∞ [{finite:.3g}, ∞]", "∞", "∞"]  # the test split's median, range, ratios


def test_files_of_schema_1_load_as_they_were_written_and_judged():
    old = json.loads((DATA / "evaluation_v1.json").read_text())
    assert old["schema_version"] == 1 and all("measure" not in t for t in old["targets"])
    r = results.load(DATA / "evaluation_v1.json")
    assert r.to_dict() == {**old, "schema_version": 2, "targets": [
        {**t, "measure": results.V1_TARGET_MEASURES[t["name"]]} for t in old["targets"]]}
    assert [t.status for t in r.targets] == [t["status"] for t in old["targets"]]
    assert results_markdown(r).startswith(f"# Evaluation of {old['runs_dir']}")

    bench = json.loads((DATA / "benchmark_v1.json").read_text())
    assert bench["schema_version"] == 1 and "judged_on" not in bench["protocol"] and bench["dataset"] == "hand"
    b = results.load(DATA / "benchmark_v1.json")
    assert b.protocol.judged_on == ("vs_plain", "identified")  # the hand's sets under schema 1
    assert b.to_dict() == {**bench, "schema_version": 2,
                           "protocol": {**bench["protocol"], "judged_on": ["vs_plain", "identified"]}}
    names = [t.name for t in benchmark_targets([b])]
    assert names == ["phnn_vs_plain"] + ["structured_vs_plain"] * 2 + ["physical_vs_plain"] * 2 + [
        "physical_identified"]
    # The upgrade reads the name of a schema-1 file only: what its judging did then.
    for name, sets in (("finger", ["vs_plain"]), ("mass_spring_conservative", ["hnn_energy_vs_plain"]),
                       ("joint", [])):
        assert list(results.from_dict({**bench, "dataset": name}).protocol.judged_on) == sets
    # A schema-2 file is read as it says, whatever its name.
    current = b.to_dict()
    renamed = results.from_dict({**current, "dataset": "finger", "protocol": {**current["protocol"], "judged_on": []}})
    assert renamed.protocol.judged_on == () and benchmark_targets([renamed]) == []


def test_bad_files_are_rejected_with_the_path_of_what_is_wrong(evaluated, tmp_path):
    d = json.loads(evaluated["joint"].read_text())
    with pytest.raises(ValueError, match="schema_version must be at most 2, got 3"):
        results.from_dict({**d, "schema_version": 3})
    bad = copy.deepcopy(d)
    del bad["splits"]["test"]["models"]["nn"]["horizons"]["1s"]["q_rmse"]["iqr"]
    with pytest.raises(ValueError, match=r"EvaluationResults\.splits\.test\.models\.nn\.horizons\.1s\.q_rmse: "
                                         r"lacks \['iqr'\]"):
        results.from_dict(bad)
    bad = copy.deepcopy(d)
    bad["models"]["nn"]["colour"] = "red"
    with pytest.raises(ValueError, match=r"EvaluationResults\.models\.nn: unknown key\(s\) \['colour'\]"):
        results.from_dict(bad)
    bad = copy.deepcopy(d)
    bad["splits"]["test"]["trajectories"] = "two"
    with pytest.raises(ValueError, match=r"EvaluationResults\.splits\.test\.trajectories must be int, got 'two'"):
        results.from_dict(bad)
    (tmp_path / RESULTS_JSON).write_text(json.dumps({**d, "schema_version": 0}))
    with pytest.raises(ValueError, match=f"{tmp_path / RESULTS_JSON}: evaluation results: schema_version"):
        results.load(tmp_path / RESULTS_JSON)


def test_records_are_frozen(evaluated):
    r = results.load(evaluated["joint"])
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.splits["test"].models["nn"].horizons["1s"].q_rmse.median = 0.0  # type: ignore[misc]


def test_the_benchmark_table_names_the_learners_that_ran_to_the_cap():
    record = results.load(DATA / "benchmark_v1.json")  # 2 seeds per learner, every one "completed"
    first, second, *rest = record.models
    plateau = "plateau at epoch 12 (best epoch 9)"
    stopped = {first: ("completed", "completed"), second: ("completed", plateau),
               **{n: (plateau, plateau) for n in rest}}
    record = dataclasses.replace(record, models={n: dataclasses.replace(m, stopped=stopped[n])
                                                 for n, m in record.models.items()})
    cap = record.protocol.epochs * record.protocol.steps_per_epoch
    assert benchmark_summary(record).splitlines()[-1] == \
        f"On the {cap}-step cap, not on a plateau: in every seed {first}; in some {second} (1/2)."


def test_the_benchmark_table_says_how_long_it_took_and_on_what_where_the_record_says():
    from pipeline.records.run import Machine

    record = results.load(DATA / "benchmark_v1.json")
    assert record.machine is None and benchmark_summary(record).splitlines()[0].endswith("plateau stopping)")
    timed = dataclasses.replace(record, seconds=125.0, machine=Machine(cpu="AMD EPYC", vendor="AuthenticAMD", cores=2,
                                                                      mkl_branch="AVX2"))
    assert benchmark_summary(timed).splitlines()[0].endswith(
        "; 2 min 5 s on AMD EPYC, 2 cores, the runs it found finished not counted)")
