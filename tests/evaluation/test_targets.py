"""Targets: each is a measured value against a threshold, MET, MISSED or NOT EVALUATED, by its protocol."""

from __future__ import annotations

import pytest

from pipeline.evaluation.targets import Target, target_horizons, targets


def _dicts(results: dict) -> list[dict]:
    return [t.to_dict() for t in targets(results)]


def _fake_results(values: dict[str, float | None], *, paper: bool) -> dict:
    kinds = {"nn": "nn", "node": "node", "phnn": "phnn"}
    models = {n: {"kind": kinds[n], "family": "plain" if n in ("nn", "node") else "hamiltonian"} for n in values}
    horizon = {"label": "5s", "seconds": 5.0, "clipped": False}
    split = {"horizons": [horizon], "models": {n: {"horizons": {"5s": {"q_rmse": {"median": v}}}}
                                               for n, v in values.items()}}
    return {"models": models, "protocol": {"paper": paper, "conservative": False}, "splits": {"test": split}}


def test_targets_state_ratios_and_met_or_missed():
    met = _dicts(_fake_results({"nn": 0.4, "node": 0.2, "phnn": 0.1}, paper=False))
    assert met[0]["status"] == "MET" and met[0]["ratio"] == pytest.approx(0.5)
    assert (met[0]["hamiltonian_model"], met[0]["reference_model"]) == ("phnn", "node")
    assert met[1] == {**met[1], "split": "test_ood", "status": "NOT EVALUATED", "reason": "split not evaluated"}
    missed = _dicts(_fake_results({"nn": 0.1, "phnn": None}, paper=True))  # phnn diverged
    assert missed[0]["status"] == "MISSED" and missed[0]["ratio"] is None
    paper = [t for t in missed if t["name"] == "paper_hamiltonian_vs_nn" and t["split"] == "test"]
    assert paper[0]["status"] == "NOT EVALUATED" and paper[0]["reason"] == "horizon not evaluated"  # no 10 s
    assert _dicts(_fake_results({"nn": 0.1}, paper=False))[0]["reason"] == "no Hamiltonian run"


def test_energy_conservation_target_on_conservative_variants():
    def fake(hnn_error: float) -> dict:
        h = {"label": "400s", "seconds": 400.0, "requested_s": 400.0, "clipped": False}
        entry = lambda e: {"horizons": {"400s": {"energy_error": {"median": e}, "q_rmse": {"median": 1.0}}}}  # noqa: E731
        # the protocol says conservative; the model's name says nothing
        return {"dataset": {"model_name": "joint"}, "protocol": {"paper": False, "conservative": True},
                "models": {"nn": {"kind": "nn", "family": "plain"}, "hnn": {"kind": "hnn", "family": "hamiltonian"}},
                "splits": {"test": {"horizons": [h], "models": {"nn": entry(0.3), "hnn": entry(hnn_error)}}}}

    assert {t["name"] for t in _dicts(fake(4e-4))} == {"hnn_energy_conservation"}
    met = [t for t in _dicts(fake(4e-4)) if t["name"] == "hnn_energy_conservation"]
    assert met == [{**met[0], "status": "MET", "energy_error": 4e-4, "plain_energy_error": {"nn": 0.3}}]
    missed = [t for t in _dicts(fake(2e-3)) if t["name"] == "hnn_energy_conservation"]
    assert missed[0]["status"] == "MISSED"




def test_met_means_a_finite_value_at_most_the_threshold():
    assert Target("t", "test", 0.5, "ratio", value=0.5).status == "MET"
    assert Target("t", "test", 0.5, "ratio", value=0.51).status == "MISSED"
    assert Target("t", "test", 0.5, "ratio", value=None).status == "MISSED"  # diverged
    skipped = Target("t", "test", 0.5, "ratio", value=0.1, reason="no hnn run")
    assert skipped.status == "NOT EVALUATED" and "ratio" not in skipped.to_dict()


def test_the_targets_add_the_horizons_their_protocol_needs():
    assert target_horizons({"paper": False, "conservative": False}, 10.0) == [5.0]
    assert target_horizons({"paper": True, "conservative": False}, 10.0) == [5.0, 10.0]
    assert target_horizons({"paper": False, "conservative": True}, 400.0) == [5.0, 400.0]


def _bench(models: dict, horizons=("5s",)) -> dict:
    def entry(test, ood=None, energy=None, family="plain"):
        spread = lambda v: {"median": v}  # noqa: E731
        out = {"family": family, "q_rmse": {"test": {h: spread(test) for h in horizons},
                                            "test_ood": {h: spread(ood if ood is not None else test)
                                                         for h in horizons}}}
        if energy is not None:
            out["energy_error"] = {"test": {horizons[-1]: spread(energy)}}
        return out
    return {"horizons": list(horizons), "models": {k: entry(*v) for k, v in models.items()}}


def test_benchmark_targets_judge_the_median_over_seeds_against_the_best_of_nn_and_node():
    from pipeline.evaluation.targets import benchmark_targets

    finger = _bench({"nn": (0.02,), "node": (0.01,), "accel": (0.001,), "structured": (0.009, 0.006),
                     "phnn": (0.03,), "physical": (0.001,)})
    finger["models"]["physical"]["identified_worst_pct"] = {"median": 1.0}
    got = {(t.name, t.details.get("dataset"), t.split): t for t in benchmark_targets({"finger": finger})}
    s = got[("structured_vs_plain", "finger", "test")]
    assert s.status == "MET" and s.value == pytest.approx(0.9) and s.details["reference_model"] == "node"  # not accel
    assert got[("structured_vs_plain", "finger", "test_ood")].status == "MISSED"  # 0.6 > 0.5
    assert got[("phnn_vs_plain", "finger", "test")].status == "MISSED"  # 3x > 2x
    assert got[("physical_vs_plain", "finger", "test")].status == "MET"
    assert got[("structured_vs_plain", "hand", "test")].status == "NOT EVALUATED"
    conservative = _bench({"nn": (0.1, None, 0.5), "hnn": (0.1, None, 5e-5, "hamiltonian")}, ("1s", "400s"))
    energy = [t for t in benchmark_targets({"joint_conservative": conservative}) if t.name == "hnn_energy_100_periods"]
    assert energy[0].status == "MET" and energy[0].details["plain"] == {"nn": 0.5}
    assert energy[1].status == "NOT EVALUATED"  # the finger's was not benchmarked
    spring = _bench({"nn": (0.1, None, 0.2), "node": (0.1, None, 0.05), "hnn": (0.1, None, 4e-4, "hamiltonian")},
                    ("1s", "320s"))
    ratio = [t for t in benchmark_targets({"mass_spring_conservative": spring}) if t.name == "hnn_vs_plain_mass_spring"]
    assert ratio[0].value == pytest.approx(4e-4 / 0.05) and ratio[0].details["reference_model"] == "node"
    assert ratio[0].status == "MET"  # 125x below the best plain learner's
    spring["models"]["hnn"]["energy_error"]["test"]["320s"]["median"] = 1e-3  # only 50x
    assert [t for t in benchmark_targets({"mass_spring_conservative": spring})
            if t.name == "hnn_vs_plain_mass_spring"][0].status == "MISSED"
