"""The benchmark protocol: the same search and seeds for every learner, resumable, summarised with its spread."""

from __future__ import annotations

import dataclasses
import json

import pytest

from pipeline.benchmarks.benchmark import AFTER_SEEDS, run_dataset
from pipeline.benchmarks.protocol import Protocol
from pipeline.benchmarks.search import AFTER_SEARCH
from pipeline.evaluation.cache import ROLLOUTS_DIR
from pipeline.evaluation.report import RESULTS_JSON
from pipeline.records.results import BenchmarkProtocol, BenchmarkResults, load
from pipeline.records.run import RUN_JSON

TINY = dict(learners=("nn", "hnn"), seeds=2, lr_factors=(1.0, 3.0), rollout_steps=4, search_epochs=2, epochs=2,
            steps_per_epoch=5, patience=2, horizons_s=(0.5,), evaluate_kwargs=(("max_trajectories", 2),), workers=1)


@pytest.fixture(scope="module")
def bench(joint_h5, tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "joint"
    protocol = Protocol(**TINY, overrides=(("hnn", (("integrator", "midpoint"),)),))
    lines: list[str] = []
    return out, protocol, run_dataset(joint_h5, out, protocol, progress=lines.append).to_dict(), lines


def test_every_learner_gets_the_same_search_and_seeds(bench):
    out, protocol, results, _ = bench
    assert set(results["models"]) == {"nn", "hnn"}
    nn, hnn = results["models"]["nn"], results["models"]["hnn"]
    assert set(nn["search"]) == {"lr1x_roll0", "lr3x_roll0"}  # nn has no field: no multi-step candidate
    assert len(hnn["search"]) == 3 and sum(k.endswith("_roll4") for k in hnn["search"]) == 1  # + multi-step
    for entry in (nn, hnn):
        assert entry["setting"] in entry["search"]
        assert min(entry["search"], key=entry["search"].get) == entry["setting"]  # chosen on val
        assert len(entry["steps"]) == len(entry["seconds"]) == protocol.seeds
        assert all(s <= protocol.epochs * protocol.steps_per_epoch for s in entry["steps"])  # one budget
        spread = entry["q_rmse"]["test"]["0.5s"]
        assert len(spread["values"]) == protocol.seeds and spread["min"] <= spread["median"] <= spread["max"]
    hnn_run = json.loads((out / "seed1" / "hnn" / RUN_JSON).read_text())
    assert hnn_run["train_config"]["integrator"] == "midpoint" and hnn_run["train_config"]["seed"] == 1
    assert json.loads((out / RESULTS_JSON).read_text()) == results
    # every rollout made once: MuJoCo's floors for both seed folders, each seed's run in its own
    assert len(list((out / ROLLOUTS_DIR).glob("*.npz"))) == 1 + len(results["models"]) * protocol.seeds
    record = load(out / RESULTS_JSON)
    assert isinstance(record, BenchmarkResults) and record.models["hnn"].setting == hnn["setting"]


def test_each_batchs_time_to_go_names_what_the_dataset_does_after_it(bench):
    lines = bench[3]

    def batch(what: str) -> list[str]:
        return [line for line in lines if line.startswith(f"joint: {what}: ")]

    for what, then in (("search runs", f"the multi-step search runs, {AFTER_SEARCH}"),
                       ("multi-step search runs", AFTER_SEARCH), ("seed runs", AFTER_SEEDS)):
        counted = batch(what)
        assert counted, what
        assert all(line.endswith(f" to go before {then}") for line in counted[:-1]), counted
        assert counted[-1].endswith(" done")  # the last says only that its batch is done
    assert not any(" before " in line for line in batch("seed folders evaluated"))  # nothing follows


def test_the_halving_search_tries_every_setting_and_stops_the_hopeless_at_the_first_rung(joint_h5, tmp_path):
    from pipeline.benchmarks.search import HALVING_JSON, Halved

    protocol = Protocol(**{**TINY, "lr_factors": (1e-4, 1.0), "search_epochs": 3, "patience": 3, "seeds": 1,
                           "steps_per_epoch": 20},
                        search="halving", halving_min_epochs=1)
    out = tmp_path / "joint"
    results = run_dataset(joint_h5, out, protocol).to_dict()
    nn, hnn = results["models"]["nn"], results["models"]["hnn"]
    assert list(nn["search"]) == ["lr1x_roll0", "lr0.0001x_roll0"]  # the default first; no field: no multi-step
    assert list(hnn["search"]) == ["lr1x_roll0", "lr0.0001x_roll0", "lr1x_roll4", "lr0.0001x_roll4"]
    assert nn["search_stopped"] == {"lr1x_roll0": "completed", "lr0.0001x_roll0": "pruned at epoch 1"}
    for entry in (nn, hnn):
        stopped = entry["search_stopped"]
        assert stopped[next(iter(stopped))] == "completed"  # the first has nothing to lose to
        assert any(s == "pruned at epoch 1" for s in stopped.values())  # not the best at the first rung
        finished = {k: v for k, v in entry["search"].items() if not stopped[k].startswith("pruned")}
        assert entry["setting"] == min(finished, key=finished.get)  # chosen on val among those run to the end
    assert results["protocol"]["search"] == "halving" and results["protocol"]["halving_min_epochs"] == 1
    written = out / "halving" / "hnn" / HALVING_JSON
    stamp = written.stat().st_mtime_ns
    again = run_dataset(joint_h5, out, protocol).to_dict()  # resumed: each kind's search is read back
    assert written.stat().st_mtime_ns == stamp and again["models"] == results["models"]
    run_dataset(joint_h5, out, dataclasses.replace(protocol, halving_min_epochs=2))  # another search: run again
    assert written.stat().st_mtime_ns > stamp and Halved.from_dict(json.loads(written.read_text())).min_epochs == 2
    with pytest.raises(ValueError, match="search must be one of"):
        Protocol(search="random")
    with pytest.raises(ValueError, match=r"halving_min_epochs \(15\) must be below search_epochs \(15\)"):
        Protocol(search="halving", halving_min_epochs=15)


def test_a_finished_benchmark_resumes_without_training_again(bench, joint_h5):
    out, protocol, results, _ = bench
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob(RUN_JSON)}
    again = run_dataset(joint_h5, out, protocol).to_dict()
    assert {p: p.stat().st_mtime_ns for p in out.rglob(RUN_JSON)} == stamps
    assert again["models"] == results["models"]


def test_a_run_trained_again_is_evaluated_again(bench, joint_h5):
    import shutil

    out, protocol, results, _ = bench
    seed = out / "seed0"
    evaluated = (seed / RESULTS_JSON).stat().st_mtime_ns
    untouched = (out / "seed1" / RESULTS_JSON).stat().st_mtime_ns
    shutil.rmtree(seed / "hnn")  # retrain one learner of one seed
    again = run_dataset(joint_h5, out, protocol).to_dict()
    assert (seed / RESULTS_JSON).stat().st_mtime_ns > evaluated
    assert (out / "seed1" / RESULTS_JSON).stat().st_mtime_ns == untouched  # nothing in it was trained again
    assert again["models"]["hnn"]["q_rmse"] == results["models"]["hnn"]["q_rmse"]  # the same seed: the same run


def test_bad_protocols_are_rejected():
    with pytest.raises(ValueError, match="unknown learners"):
        Protocol(learners=("lstm",))
    with pytest.raises(ValueError, match="seeds must be >= 1"):
        Protocol(seeds=0)
    with pytest.raises(ValueError, match=r"judged_on: unknown target set\(s\) \['hand'\]: expected some of"):
        Protocol(judged_on=("vs_plain", "hand"))
    with pytest.raises(ValueError, match=r"nn takes no option\(s\) \['epoch'\]"):  # refused before any run
        Protocol(overrides=(("nn", (("epoch", 5),)),))
    with pytest.raises(ValueError, match="settings: 'sysid' is not a learner with a learning rate to search"):
        Protocol(settings=(("sysid", "lr1x_roll8"),))
    with pytest.raises(ValueError, match=r"settings: nn='fast' is not a setting such as lr1x_roll8"):
        Protocol(settings=(("nn", "fast"),))


def test_results_json_records_every_field_of_the_protocol():
    assert [f.name for f in dataclasses.fields(BenchmarkProtocol)] == [f.name for f in dataclasses.fields(Protocol)]
    protocol = Protocol(judged_on=("hnn_energy",), overrides=(("hnn", (("integrator", "midpoint"),)),),
                        settings=(("nn", "lr3x_roll8"),))
    assert BenchmarkProtocol(**protocol.to_dict()).to_dict() == json.loads(json.dumps(protocol.to_dict()))
    assert "settings" not in Protocol().to_dict()  # as a record written before settings were recorded holds it


def test_cli_benchmark_and_its_readme_headline(joint_h5, tmp_path, capsys):
    from pipeline.cli.common import BENCHMARK_BLOCK
    from pipeline.cli.main import main

    out = tmp_path / "bench"
    assert main(["benchmark", "--data", str(joint_h5), "--out", str(out), "--learners", "nn,node", "--seeds", "1",
                 "--lr-factors", "1", "--rollout-steps", "0", "--search-epochs", "1", "--epochs", "1",
                 "--steps-per-epoch", "3", "--horizons", "0.5,5", "--max-trajectories", "1", "--workers", "1",
                 "--set", "node:batch_size=64", "--judged-on", "vs_plain"]) == 0
    record = json.loads((out / "joint" / "seed0" / "node" / RUN_JSON).read_text())
    assert record["train_config"]["batch_size"] == 64
    assert json.loads((out / "joint" / RESULTS_JSON).read_text())["protocol"]["judged_on"] == ["vs_plain"]
    readme = tmp_path / "README.md"
    readme.write_text(f"x\n{BENCHMARK_BLOCK.begin}\nold\n{BENCHMARK_BLOCK.end}\ny\n")
    assert main(["results", str(out / "joint"), "--readme", str(readme)]) == 0
    text = readme.read_text()
    assert "| node | lr1x_roll0 |" in text and "x best of nn, node" in text and "old" not in text
    # judged on the recorded set, under the dataset's own name: no structured learner was benchmarked
    assert "- structured_vs_plain (joint, test): NOT EVALUATED (not benchmarked)" in text
    assert "physical_identified" not in text
    assert main(["benchmark", "--data", str(joint_h5), "--out", str(out), "--set", "nn-batch"]) == 2
    assert "LEARNER:FIELD=VALUE" in capsys.readouterr().err
    assert main(["benchmark", "--data", str(joint_h5), "--out", str(out), "--judged-on", "joint"]) == 1
    assert "judged_on: unknown target set(s) ['joint']" in capsys.readouterr().err


def test_the_headline_is_each_learners_ratio_to_the_best_plain_one_and_hnns_energy(bench, tmp_path):
    import dataclasses

    from pipeline.cli.common import HEADLINE_BLOCK
    from pipeline.cli.main import main
    from pipeline.evaluation.report import benchmark_headline
    from pipeline.records import results as records

    out, _, raw, _ = bench
    record = records.load(out / "results.json")
    text = benchmark_headline([record])
    nn, hnn = (raw["models"][k]["q_rmse"]["test"]["5s"] for k in ("nn", "hnn"))
    row = next(line for line in text.splitlines() if line.startswith("| **joint** |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1] == f"{nn['median']:.3g} (nn)"  # node is not benchmarked here: nn is the best plain

    def spread(cell: str) -> list[float]:  # "median [min, max]", shown to 2 significant digits
        return [float(x.replace(",", "")) for x in cell.replace("[", " ").replace("]", " ").split()]

    for cell, learner in ((cells[2], nn), (cells[3], hnn)):
        shown = spread(cell.replace(", ", " "))
        exact = [learner[k] / nn["median"] for k in ("median", "min", "max")]
        assert shown == pytest.approx(exact, rel=0.05)  # 2 significant digits round by at most 5 %
    assert "conservative system" not in text  # not judged on energy
    judged = dataclasses.replace(record, protocol=dataclasses.replace(record.protocol, judged_on=("hnn_energy",)))
    energy = benchmark_headline([judged])
    longest = raw["horizons"][-1]
    hnn_energy, nn_energy = (raw["models"][k]["energy_error"]["test"][longest]["median"] for k in ("hnn", "nn"))
    assert f"| **joint** | {longest} |" in energy and f"{hnn_energy / nn_energy:.3g} |" in energy
    assert "| **joint** | " + f"{nn['median']:.3g}" not in energy  # judged on energy only
    readme = tmp_path / "README.md"
    readme.write_text(f"a\n{HEADLINE_BLOCK.begin}\nold\n{HEADLINE_BLOCK.end}\nb\n")
    assert main(["results", "--headline", "--readme", str(readme), str(out / "results.json")]) == 0
    assert readme.read_text() == f"a\n{HEADLINE_BLOCK.begin}\n{text}{HEADLINE_BLOCK.end}\nb\n"
    assert main(["results", "--headline", str(out.parent / "none")]) == 1
