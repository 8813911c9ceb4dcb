"""The project's targets: what is judged, against what, and the one place that says what MET means.

Every target compares one measured number with a threshold (``Target``). The protocol they
depend on (the paper's preset, the conservative data) is read from the evaluated results, which
take it from run.json and the dataset, never from a folder or model name:

- ``hamiltonian_vs_plain`` (test, test_ood): the best structured model's (Hamiltonian or
  physical family) median q RMSE at 5 s over the best plain model's, at most 0.5;
- ``paper_hamiltonian_vs_nn`` (paper preset only): the same against ``nn`` at 10 s, at most 0.2
  (the paper itself reports 0.83);
- ``hnn_energy_conservation`` (conservative data only, instead of the accuracy target): hnn's
  median relative energy error after the whole trajectory (about 100 periods), at most 1e-3.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

from pipeline.evaluation.metrics import horizon_label

REFERENCE_HORIZON_S = 5.0  # main comparison horizon (ratio column, targets)
PAPER_HORIZON_S = 10.0  # the paper protocol's comparison horizon
TARGET_RATIO = 0.5
PAPER_TARGET_RATIO = 0.2
CONSERVATIVE_ENERGY_TARGET = 1e-3  # hnn's relative energy error after ~100 periods without damping
STRUCTURED_FAMILIES = ("hamiltonian", "physical")  # judged against the plain family


@dataclasses.dataclass(frozen=True)
class Target:
    """One target: a measured value against a threshold.

    Attributes:
        name: which target (see the module docstring).
        split: the split it is judged on.
        threshold: the largest value that meets it.
        measure: the name of the measured value in ``to_dict`` (``ratio``, ``energy_error``).
        value: the measured value; None when it is not finite (a diverged rollout).
        reason: why it could not be evaluated, or None.
        details: what the report shows beside it (models, horizons, the compared values).
    """

    name: str
    split: str
    threshold: float
    measure: str
    value: float | None = None
    reason: str | None = None
    details: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def status(self) -> str:
        """``MET`` when the value is finite and at most the threshold, ``MISSED`` otherwise, and
        ``NOT EVALUATED`` when there was nothing to measure."""
        if self.reason is not None:
            return "NOT EVALUATED"
        return "MET" if self.value is not None and self.value <= self.threshold else "MISSED"

    def to_dict(self) -> dict[str, Any]:
        out = {"name": self.name, "split": self.split, "threshold": self.threshold, **self.details}
        if self.reason is not None:
            out["reason"] = self.reason
        else:
            out[self.measure] = self.value
        out["status"] = self.status
        return out


def target_horizons(protocol: Mapping[str, Any], duration_s: float) -> list[float]:
    """The horizons (s) the targets need, added to the requested ones when missing."""
    out = [REFERENCE_HORIZON_S]
    if protocol.get("paper"):
        out.append(PAPER_HORIZON_S)
    if protocol.get("conservative"):
        out.append(duration_s)  # the whole trajectory: about 100 periods
    return out


def _median(split_record: Mapping, name: str, label: str) -> float | None:
    entry = split_record["models"].get(name)
    if entry is None or label not in entry["horizons"]:
        return None
    return entry["horizons"][label]["q_rmse"]["median"]


def best_model(split_record: Mapping, names: Sequence[str], label: str) -> tuple[str, float | None] | None:
    """The model among ``names`` with the lowest median q RMSE at horizon ``label`` (None counts as inf)."""
    scored = [(n, _median(split_record, n, label)) for n in names if n in split_record["models"]]
    if not scored:
        return None
    return min(scored, key=lambda kv: math.inf if kv[1] is None else kv[1])


def _ratio_target(results: Mapping[str, Any], name: str, split: str, horizon_s: float, structured: Sequence[str],
                  refs: Sequence[str], ref_label: str, threshold: float) -> Target:
    base = dict(name=name, split=split, threshold=threshold, measure="ratio")
    details: dict[str, Any] = {"requested_horizon_s": horizon_s, "reference": ref_label}
    rec = results["splits"].get(split)
    label = horizon_label(horizon_s)
    horizon = None if rec is None else next((h for h in rec["horizons"] if h["label"] == label), None)
    best_h = None if rec is None else best_model(rec, structured, label)
    best_r = None if rec is None else best_model(rec, refs, label)
    if rec is None or horizon is None or best_h is None or best_r is None:
        why = ("split not evaluated" if rec is None else "horizon not evaluated" if horizon is None
               else "no Hamiltonian run" if best_h is None else f"no {ref_label.removeprefix('best ')} run")
        return Target(**base, reason=why, details=details)
    (h_name, h_value), (r_name, r_value) = best_h, best_r
    ratio = None
    if h_value is not None and r_value not in (None, 0):
        ratio = h_value / r_value
    elif h_value is not None and r_value is None:
        ratio = 0.0  # the reference diverged, the structured model did not
    details.update(horizon_s=horizon["seconds"], clipped=horizon["clipped"], hamiltonian_model=h_name,
                   hamiltonian_q_rmse=h_value, reference_model=r_name, reference_q_rmse=r_value)
    return Target(**base, value=ratio, details=details)


def _energy_target(split: str, rec: Mapping, hnns: Sequence[str], plain: Sequence[str]) -> Target:
    """hnn's relative energy error at the longest horizon (about 100 periods), with the plain models' beside it."""
    horizon = max(rec["horizons"], key=lambda h: h["seconds"])
    base = dict(name="hnn_energy_conservation", split=split, threshold=CONSERVATIVE_ENERGY_TARGET,
                measure="energy_error")
    details: dict[str, Any] = {"horizon_s": horizon["seconds"], "reference": "relative energy error"}

    def error(name: str) -> float | None:
        entry = rec["models"].get(name)
        return None if entry is None else entry["horizons"][horizon["label"]]["energy_error"]["median"]

    if not hnns:
        return Target(**base, reason="no hnn run", details=details)
    best = min(hnns, key=lambda n: math.inf if error(n) is None else error(n))
    own = rec["models"][best]["horizons"][horizon["label"]].get("learned_energy_drift", {}).get("median")
    details.update(hamiltonian_model=best, learned_energy_drift=own, plain_energy_error={n: error(n) for n in plain})
    return Target(**base, value=error(best), details=details)


def targets(results: Mapping[str, Any]) -> list[Target]:
    """Every target that applies to evaluated results (``results.json`` without its targets).

    A conservative dataset is judged on energy conservation alone (and a paper-preset folder also
    on its own target); the 0.5x accuracy target is the damped, actuated models'.
    """
    models, protocol = results["models"], results["protocol"]
    structured = [n for n, m in models.items() if m["family"] in STRUCTURED_FAMILIES]
    plain = [n for n, m in models.items() if m["family"] == "plain"]
    nn = [n for n, m in models.items() if m["kind"] == "nn"]
    out = []
    if not protocol.get("conservative"):
        out += [_ratio_target(results, "hamiltonian_vs_plain", s, REFERENCE_HORIZON_S, structured, plain,
                              "best plain", TARGET_RATIO) for s in ("test", "test_ood")]
    if protocol.get("paper"):
        out += [_ratio_target(results, "paper_hamiltonian_vs_nn", s, PAPER_HORIZON_S, structured, nn, "nn",
                              PAPER_TARGET_RATIO) for s in ("test", "test_ood")]
    if protocol.get("conservative"):
        hnns = [n for n, m in models.items() if m["kind"] == "hnn"]
        out += [_energy_target(split, rec, hnns, plain) for split, rec in results["splits"].items()]
    return out


# Issue 10's targets, judged on the benchmark (every learner tuned on val, median over seeds):
# (name, learner, split, threshold) against the best of nn and node at 5 s, on the finger and the hand.
BENCHMARK_RATIO_TARGETS = (
    ("structured_vs_plain", "structured", "test", 1.0), ("structured_vs_plain", "structured", "test_ood", 0.5),
    ("phnn_vs_plain", "phnn", "test", 2.0),
    ("physical_vs_plain", "physical", "test", 0.2), ("physical_vs_plain", "physical", "test_ood", 0.2),
)
BENCHMARK_DATASETS = ("finger", "hand")
BENCHMARK_REFERENCES = ("nn", "node")
IDENTIFIED_TARGET_PCT = 5.0  # the hand's separately identifiable parameters, physical model
BENCHMARK_ENERGY_TARGET = 1e-4  # conservative hnn, relative energy error after ~100 periods
MASS_SPRING_ENERGY_RATIO = 0.01  # hnn's energy error at least 100x below the best plain learner's


def benchmark_targets(results: Mapping[str, Mapping[str, Any]]) -> list[Target]:
    """Issue 10's targets from benchmark results by dataset name (``benchmark/<dataset>/results.json``)."""
    label = horizon_label(REFERENCE_HORIZON_S)
    out = []
    for dataset in BENCHMARK_DATASETS:
        rec = results.get(dataset)
        for name, kind, split, threshold in BENCHMARK_RATIO_TARGETS:
            base = dict(name=name, split=split, threshold=threshold, measure="ratio")
            details: dict[str, Any] = {"dataset": dataset, "model": kind, "horizon_s": REFERENCE_HORIZON_S}
            if rec is None or kind not in rec["models"]:
                out.append(Target(**base, reason="not benchmarked", details=details))
                continue
            refs = {r: rec["models"][r]["q_rmse"][split][label]["median"] for r in BENCHMARK_REFERENCES
                    if r in rec["models"]}
            value = rec["models"][kind]["q_rmse"][split][label]["median"]
            best = min(refs, key=refs.get) if refs else None
            ratio = None if best is None or not math.isfinite(value) else value / refs[best]
            details.update(q_rmse=value, reference_model=best, reference_q_rmse=refs.get(best))
            out.append(Target(**base, value=ratio, details=details))
    hand = results.get("hand", {}).get("models", {}).get("physical", {})
    worst = hand.get("identified_worst_pct")
    out.append(Target("physical_identified", "train", IDENTIFIED_TARGET_PCT, "error_pct",
                      value=None if worst is None else worst["median"],
                      reason=None if worst is not None else "not benchmarked", details={"dataset": "hand"}))
    for dataset in ("joint_conservative", "finger_conservative"):
        rec = results.get(dataset)
        details = {"dataset": dataset, "model": "hnn"}
        if rec is None or "hnn" not in rec["models"]:
            out.append(Target("hnn_energy_100_periods", "test", BENCHMARK_ENERGY_TARGET, "energy_error",
                              reason="not benchmarked", details=details))
            continue
        longest = rec["horizons"][-1]
        value = rec["models"]["hnn"]["energy_error"]["test"][longest]["median"]
        details.update(horizon=longest, plain={k: m["energy_error"]["test"][longest]["median"]
                                               for k, m in rec["models"].items() if m["family"] == "plain"})
        out.append(Target("hnn_energy_100_periods", "test", BENCHMARK_ENERGY_TARGET, "energy_error",
                          value=value if math.isfinite(value) else None, details=details))
    out.append(_mass_spring_target(results.get("mass_spring_conservative")))
    return out


def _mass_spring_target(rec: Mapping[str, Any] | None) -> Target:
    """hnn's energy error after ~100 periods of the ideal mass-spring, over the best plain learner's."""
    base = dict(name="hnn_vs_plain_mass_spring", split="test", threshold=MASS_SPRING_ENERGY_RATIO, measure="ratio")
    details: dict[str, Any] = {"dataset": "mass_spring_conservative", "model": "hnn"}
    if rec is None or "hnn" not in rec["models"]:
        return Target(**base, reason="not benchmarked", details=details)
    longest = rec["horizons"][-1]
    errors = {k: m["energy_error"]["test"][longest]["median"] for k, m in rec["models"].items()}
    plain = {k: v for k, v in errors.items() if rec["models"][k]["family"] == "plain" and math.isfinite(v)}
    if not plain:
        return Target(**base, reason="no plain learner benchmarked", details=details)
    best = min(plain, key=plain.get)
    value = errors["hnn"] / plain[best] if math.isfinite(errors["hnn"]) and plain[best] > 0 else None
    details.update(horizon=longest, energy_error=errors["hnn"], reference_model=best,
                   reference_energy_error=plain[best])
    return Target(**base, value=value, details=details)
