"""Targets: each is a measured value against a threshold, MET, MISSED or NOT EVALUATED, by its protocol;
a benchmark's by the target sets its protocol records, whatever the dataset is called."""

from __future__ import annotations

import dataclasses

import pytest

from pipeline.benchmarks.protocol import Protocol
from pipeline.evaluation.targets import (
    BENCHMARK_TARGET_SETS,
    CONSERVATIVE_ENERGY_TARGET,
    TARGET_RATIO,
    Target,
    benchmark_targets,
    target_horizons,
    targets,
)
from pipeline.records.results import (
    BenchmarkModel,
    BenchmarkProtocol,
    BenchmarkResults,
    DatasetInfo,
    EnergySeries,
    EvaluationProtocol,
    EvaluationResults,
    Growth,
    Horizon,
    HorizonMetrics,
    ModelInfo,
    Source,
    SplitResults,
    Spread,
    Summary,
    Truth,
)

# ----------------------------------------------------------------------------- records built by hand


def _summary(median: float | None) -> Summary:
    return Summary(median=median, mean=median, q25=median, q75=median, iqr=None if median is None else 0.0,
                   diverged=int(median is None), n=1)


def _metrics(q_rmse: float | None, energy_error: float | None = 1.0) -> HorizonMetrics:
    s = _summary(q_rmse)
    return HorizonMetrics(q_rmse=s, q_rmse_joints={}, q_mae=s, q_mae_joints={}, p_rmse=s, p_rmse_joints={},
                          p_mae=s, p_mae_joints={}, energy_error=_summary(energy_error))


def _split(horizons: list[Horizon], sources: dict[str, dict[str, HorizonMetrics]]) -> SplitResults:
    return SplitResults(trajectories=1, indices=(0,), excitation={"free": 1}, records=2, duration_s=1.0,
                        horizons=tuple(horizons), energy_mapping_mismatch=0.0, truth=Truth(horizons={}),
                        models={n: Source(horizons=h) for n, h in sources.items()}, floors={},
                        growth=Growth(seconds=(), q_rmse={}, p_rmse={}), energy_error_series=EnergySeries((), {}))


def _model(kind: str, family: str) -> ModelInfo:
    return ModelInfo(kind=kind, family=family, preset=None, best_epoch=1, best_val_rollout_rmse=0.1,
                     stopped="completed", epochs=1, train_seconds=1.0, paper_table=False)


def _evaluation(models: dict[str, ModelInfo], splits: dict[str, SplitResults], *, paper: bool = False,
                conservative: bool = False) -> EvaluationResults:
    protocol = EvaluationProtocol(paper=paper, paper_reason="", conservative=conservative, splits=tuple(splits),
                                  excitation=None, max_trajectories=None, horizons_requested_s=(5.0,),
                                  reference_horizon_s=5.0, target_ratio=TARGET_RATIO, paper_target_ratio=0.2,
                                  perturbation=1e-6, energy_floor=1e-3)
    dataset = DatasetInfo(path="d.h5", sha256="0" * 64, model_name="m", coordinates=("q", "p", "qdot", "pdot"),
                          dt=0.01, record_every=10, integrator="RK4", joints=("j",), all_joints=("j",),
                          independent_joints=("j",))
    return EvaluationResults(schema_version=2, runs_dir="runs/x", created_utc="", dataset=dataset, protocol=protocol,
                             models=models, splits=splits, rollout_seconds={}, identified={}, notes=(), targets=(),
                             figures=(), seconds=0.0)


def _horizon(seconds: float) -> Horizon:
    return Horizon(label=f"{seconds:g}s", requested_s=seconds, steps=round(100 * seconds), seconds=seconds,
                   clipped=False, for_targets=False)


KINDS = {"nn": ("nn", "plain"), "node": ("node", "plain"), "phnn": ("phnn", "hamiltonian"),
         "hnn": ("hnn", "hamiltonian")}


def _ratio_results(values: dict[str, float | None], *, paper: bool) -> EvaluationResults:
    split = _split([_horizon(5.0)], {n: {"5s": _metrics(v)} for n, v in values.items()})
    return _evaluation({n: _model(*KINDS[n]) for n in values}, {"test": split}, paper=paper)


def _dicts(results: EvaluationResults) -> list[dict]:
    return [t.to_dict() for t in targets(results)]


# ----------------------------------------------------------------------------- an evaluation's targets


def test_targets_state_ratios_and_met_or_missed():
    met = _dicts(_ratio_results({"nn": 0.4, "node": 0.2, "phnn": 0.1}, paper=False))
    assert met[0]["status"] == "MET" and met[0]["ratio"] == pytest.approx(0.5)
    assert (met[0]["hamiltonian_model"], met[0]["reference_model"]) == ("phnn", "node")
    assert met[1] == {**met[1], "split": "test_ood", "status": "NOT EVALUATED", "reason": "split not evaluated"}
    missed = _dicts(_ratio_results({"nn": 0.1, "phnn": None}, paper=True))  # phnn diverged
    assert missed[0]["status"] == "MISSED" and missed[0]["ratio"] is None
    paper = [t for t in missed if t["name"] == "paper_hamiltonian_vs_nn" and t["split"] == "test"]
    assert paper[0]["status"] == "NOT EVALUATED" and paper[0]["reason"] == "horizon not evaluated"  # no 10 s
    assert _dicts(_ratio_results({"nn": 0.1}, paper=False))[0]["reason"] == "no Hamiltonian run"
    assert _dicts(_ratio_results({"nn": None, "phnn": 0.1}, paper=False))[0]["ratio"] == 0.0  # nn diverged


def test_energy_conservation_target_on_conservative_variants():
    def fake(hnn_error: float) -> EvaluationResults:
        h = _horizon(400.0)
        split = _split([h], {"nn": {"400s": _metrics(1.0, 0.3)}, "hnn": {"400s": _metrics(1.0, hnn_error)}})
        # the protocol says conservative; the model's name says nothing
        return _evaluation({"nn": _model("nn", "plain"), "hnn": _model("hnn", "hamiltonian")}, {"test": split},
                           conservative=True)

    assert {t["name"] for t in _dicts(fake(4e-4))} == {"hnn_energy_conservation"}
    met = _dicts(fake(0.4 * CONSERVATIVE_ENERGY_TARGET))
    assert met == [{**met[0], "status": "MET", "energy_error": 0.4 * CONSERVATIVE_ENERGY_TARGET,
                    "plain_energy_error": {"nn": 0.3}, "learned_energy_drift": None}]
    assert _dicts(fake(2 * CONSERVATIVE_ENERGY_TARGET))[0]["status"] == "MISSED"


def test_met_means_a_finite_value_at_most_the_threshold():
    assert Target("t", "test", 0.5, "ratio", value=0.5).status == "MET"
    assert Target("t", "test", 0.5, "ratio", value=0.51).status == "MISSED"
    assert Target("t", "test", 0.5, "ratio", value=None).status == "MISSED"  # diverged
    skipped = Target("t", "test", 0.5, "ratio", value=0.1, reason="no hnn run")
    assert skipped.status == "NOT EVALUATED" and "ratio" not in skipped.to_dict()


def test_a_target_reads_back_as_written_and_its_status_must_follow():
    for t in (Target("t", "test", 0.5, "ratio", value=0.2, details={"model": "phnn", "q": [1.0, None]}),
              Target("t", "test", 0.5, "ratio", value=None), Target("t", "test", 0.5, "ratio", reason="no run")):
        assert Target.from_dict(t.to_dict()).to_dict() == t.to_dict()
    written = Target("t", "test", 0.5, "energy_error", value=0.2).to_dict()
    assert written["measure"] == "energy_error" and written["energy_error"] == 0.2
    with pytest.raises(ValueError, match="status 'MISSED' does not follow from its value"):
        Target.from_dict({**written, "status": "MISSED"})
    with pytest.raises(ValueError, match="lacks 'energy_error'"):
        Target.from_dict({k: v for k, v in written.items() if k != "energy_error"})


def test_the_targets_add_the_horizons_their_protocol_needs():
    assert target_horizons(paper=False, conservative=False, duration_s=10.0) == [5.0]
    assert target_horizons(paper=True, conservative=False, duration_s=10.0) == [5.0, 10.0]
    assert target_horizons(paper=False, conservative=True, duration_s=400.0) == [5.0, 400.0]


# ----------------------------------------------------------------------------- a benchmark's targets


def _spread(v: float | None) -> Spread:
    return Spread(values=(v,), median=v, min=v, max=v, diverged=int(v is None), n_finite=int(v is not None))


def _bench(dataset: str, models: dict, horizons=("5s",), judged_on: tuple[str, ...] = ()) -> BenchmarkResults:
    """``models``: {learner: (test, test_ood, energy, family)}: medians over seeds, test_ood and energy optional."""
    def entry(test, ood=None, energy=None, family="plain"):
        q = {"test": {h: _spread(test) for h in horizons},
             "test_ood": {h: _spread(ood if ood is not None else test) for h in horizons}}
        return BenchmarkModel(family=family, setting="lr1x_roll0", search={"lr1x_roll0": 0.1}, steps=(10,),
                              seconds=(1.0,), val_rollout_rmse=(0.1,), stopped=("completed",), q_rmse=q,
                              energy_error={"test": {horizons[-1]: _spread(energy)}})
    protocol = BenchmarkProtocol(**Protocol(judged_on=judged_on).to_dict())
    return BenchmarkResults(schema_version=2, dataset=dataset, protocol=protocol, created_utc="", seconds=0.0,
                            splits=("test", "test_ood"), horizons=tuple(horizons),
                            models={k: entry(*v) for k, v in models.items()}, seed_results=())


FINGER = {"nn": (0.02,), "node": (0.01,), "accel": (0.005, 0.02), "structured": (0.004, 0.006, None, "hamiltonian"),
          "phnn": (0.03, None, None, "hamiltonian"), "physical": (0.0009, None, None, "physical")}


def test_benchmark_targets_judge_the_median_over_seeds_against_the_best_plain_learner_accel_included():
    finger = _bench("finger", FINGER, judged_on=("vs_plain", "identified"))
    physical = dataclasses.replace(finger.models["physical"], identified_worst_pct=_spread(1.0))
    finger = dataclasses.replace(finger, models={**finger.models, "physical": physical})
    got = {(t.name, t.split): t for t in benchmark_targets([finger])}
    s = got[("structured_vs_plain", "test")]
    assert s.status == "MET" and s.value == pytest.approx(0.8) and s.details["reference_model"] == "accel"
    # the ratio to the best of nn and node alone is kept beside it
    assert s.details["nn_node_model"] == "node" and s.details["ratio_vs_nn_node"] == pytest.approx(0.4)
    assert s.details["dataset"] == "finger"
    ood = got[("structured_vs_plain", "test_ood")]
    assert ood.status == "MISSED" and ood.details["reference_model"] == "node"  # 0.6 > 0.5; accel is worse there
    assert got[("phnn_vs_plain", "test")].status == "MISSED"  # 6x > 2x
    assert got[("physical_vs_plain", "test")].status == "MET"  # 0.18
    # A better accel is a stricter reference: 0.004 / 0.003 > 1, though 0.4x the best of nn and node.
    strict = _bench("finger", {**FINGER, "accel": (0.003, 0.02)}, judged_on=("vs_plain",))
    strict_s = next(t for t in benchmark_targets([strict]) if t.name == "structured_vs_plain")
    assert strict_s.status == "MISSED" and strict_s.value > 1
    assert got[("physical_identified", "train")].status == "MET"
    no_phnn = _bench("finger", {k: v for k, v in FINGER.items() if k != "phnn"}, judged_on=("vs_plain",))
    assert [t.reason for t in benchmark_targets([no_phnn]) if t.name == "phnn_vs_plain"] == ["not benchmarked"]
    diverged = _bench("finger", {**FINGER, "structured": (None, 0.006)}, judged_on=("vs_plain",))
    diverged_s = next(t for t in benchmark_targets([diverged]) if t.name == "structured_vs_plain")
    assert diverged_s.status == "MISSED" and diverged_s.value is None

    conservative = _bench("joint_conservative", {"nn": (0.1, None, 0.5), "hnn": (0.1, None, 5e-5, "hamiltonian")},
                          ("1s", "400s"), judged_on=("hnn_energy",))
    energy = benchmark_targets([conservative])
    assert [t.name for t in energy] == ["hnn_energy_100_periods"]
    assert energy[0].status == "MET" and energy[0].details["plain"] == {"nn": 0.5}
    spring = _bench("mass_spring_conservative", {"nn": (0.1, None, 0.2), "node": (0.1, None, 0.05),
                                                 "hnn": (0.1, None, 4e-4, "hamiltonian")}, ("1s", "320s"),
                    judged_on=("hnn_energy_vs_plain",))
    ratio = benchmark_targets([spring])
    assert ratio[0].value == pytest.approx(4e-4 / 0.05) and ratio[0].details["reference_model"] == "node"
    assert ratio[0].status == "MET"  # 125x below the best plain learner's
    hnn = spring.models["hnn"]
    worse = dataclasses.replace(hnn, energy_error={"test": {"320s": _spread(1e-3)}})  # only 50x
    spring = dataclasses.replace(spring, models={**spring.models, "hnn": worse})
    assert benchmark_targets([spring])[0].status == "MISSED"


def test_a_benchmark_is_judged_on_its_recorded_sets_never_on_its_name():
    # A dataset named like the finger but recording no set is judged on nothing ...
    assert benchmark_targets([_bench("finger", FINGER)]) == []
    assert benchmark_targets([_bench("hand", FINGER)]) == []
    # ... and one of any name recording the finger's sets is judged as the finger is.
    as_finger = benchmark_targets([_bench("finger", FINGER, judged_on=("vs_plain",))])
    renamed = benchmark_targets([_bench("my_robot", FINGER, judged_on=("vs_plain",))])
    assert [t.to_dict() for t in renamed] == [{**t.to_dict(), "dataset": "my_robot"} for t in as_finger]
    assert {t.name for t in renamed} == {"structured_vs_plain", "phnn_vs_plain", "physical_vs_plain"}
    # Every set on one dataset: the sets in their declared order, datasets in the order given.
    every = _bench("x", {**FINGER, "hnn": (0.1, None, 1e-5, "hamiltonian")}, judged_on=tuple(BENCHMARK_TARGET_SETS))
    names = [t.name for t in benchmark_targets([every, _bench("y", FINGER, judged_on=("identified",))])]
    assert names == ["phnn_vs_plain"] + ["structured_vs_plain"] * 2 + ["physical_vs_plain"] * 2 + [
        "physical_identified", "hnn_energy_100_periods", "hnn_vs_plain_mass_spring", "physical_identified"]
    with pytest.raises(ValueError, match=r"judged_on: unknown target set\(s\) \['finger'\]"):
        Protocol(judged_on=("finger",))
    unknown = dataclasses.replace(every, protocol=dataclasses.replace(every.protocol, judged_on=("finger",)))
    with pytest.raises(ValueError, match=r"x: unknown target set\(s\) \['finger'\]"):
        benchmark_targets([unknown])
