"""The project's targets: what is judged, against what, and on which data.

Every target compares one measured number with a threshold (``results.Target``, the one place that
says what MET means). Which targets apply is read from the evaluated results, which take it from
run.json, the dataset and the benchmark's protocol, never from a folder, dataset or model name.

An evaluation (``targets``):

- ``hamiltonian_vs_plain`` (test, test_ood): the best structured model's (the kinds whose ``physics_informed``
  trait is set) median q RMSE at ``REFERENCE_HORIZON_S`` over the best plain model's (``reference``),
  at most ``TARGET_RATIO``;
- ``paper_hamiltonian_vs_nn`` (paper preset only): the same against the paper's baseline
  (``paper_baseline``) at ``PAPER_HORIZON_S``, at most ``PAPER_TARGET_RATIO`` (stricter than the
  paper's own result);
- ``hnn_energy_conservation`` (conservative data only, instead of the accuracy target): the
  energy-judged kind's (``energy_judged``) median relative energy error after the whole trajectory
  (about 100 periods), at most ``CONSERVATIVE_ENERGY_TARGET``.

A benchmark (``benchmark_targets``): every learner tuned on val, medians over seeds, on the target
sets its protocol names (``Protocol.judged_on``, ``BENCHMARK_TARGET_SETS``):

- ``vs_plain``: each kind with ``vs_plain`` thresholds against the best plain learner benchmarked
  (``plain_learners``: the ``reference`` kinds) at ``REFERENCE_HORIZON_S`` (``ratio_targets``);
  the ratio to the best of the first-order plain networks (``first_order``) alone is recorded beside it;
- ``identified``: the identifying kind's (``identifies``) largest error (%) of a separately identifiable parameter,
  at most ``IDENTIFIED_TARGET_PCT``;
- ``hnn_energy``: the energy-judged kind's relative energy error after the whole trajectory, at most
  ``BENCHMARK_ENERGY_TARGET``;
- ``hnn_energy_vs_plain``: the same over the best plain learner's, at most ``HNN_ENERGY_RATIO``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from pipeline.evaluation.metrics import horizon_label
from pipeline.records.results import BenchmarkResults, EvaluationResults, SplitResults, Target

REFERENCE_HORIZON_S = 5.0  # main comparison horizon (ratio column, targets)
JUDGED_SPLITS = ("test", "test_ood")  # the held-out splits every comparison is judged on
PAPER_HORIZON_S = 10.0  # the paper protocol's comparison horizon
TARGET_RATIO = 0.5
PAPER_TARGET_RATIO = 0.2
CONSERVATIVE_ENERGY_TARGET = 1e-3  # hnn's relative energy error after the whole trajectory without damping


def having(trait: str) -> tuple[str, ...]:
    """The registered kinds with a trait (``Kind``'s attributes: ``reference``, ``physics_informed``,
    ``paper_baseline``, ``energy_judged``, ``identifies``, ...), in the registry's order: who each target is about is
    the kinds' data."""
    from pipeline.kinds import REGISTRY

    return REGISTRY.where(lambda k: bool(getattr(k, trait)))


def only(trait: str) -> str | None:
    """The kind with a trait that one kind has (the paper's baseline, say); None where none has it."""
    return next(iter(having(trait)), None)


def learned_energies() -> tuple[str, ...]:
    """The structured kinds that identify no physical parameters: energies learned with none handed them."""
    identifying = set(having("identifies"))
    return tuple(k for k in having("physics_informed") if k not in identifying)


def step_references() -> dict[str, str]:
    """{objective: the kind whose step time the others' are compared with}, from the kinds' ``step_reference``."""
    from pipeline.kinds import REGISTRY

    return {objective: name for name in having("step_reference") for objective in REGISTRY[name].step_reference}


def target_horizons(*, paper: bool, conservative: bool, duration_s: float) -> list[float]:
    """The horizons (s) the targets need, added to the requested ones when missing: the reference horizon,
    the paper's under its preset, the whole trajectory (about 100 periods) on conservative data."""
    out = [REFERENCE_HORIZON_S]
    if paper:
        out.append(PAPER_HORIZON_S)
    if conservative:
        out.append(duration_s)
    return out


def _median(split: SplitResults, name: str, label: str) -> float | None:
    entry = split.models.get(name)
    if entry is None or label not in entry.horizons:
        return None
    return entry.horizons[label].q_rmse.median


def best_model(split: SplitResults, names: Sequence[str], label: str) -> tuple[str, float | None] | None:
    """The model among ``names`` with the lowest median q RMSE at horizon ``label`` (None counts as inf)."""
    scored = [(n, _median(split, n, label)) for n in names if n in split.models]
    if not scored:
        return None
    return min(scored, key=lambda kv: math.inf if kv[1] is None else kv[1])


def _ratio_target(results: EvaluationResults, name: str, split: str, horizon_s: float, structured: Sequence[str],
                  refs: Sequence[str], ref_label: str, threshold: float) -> Target:
    base = dict(name=name, split=split, threshold=threshold, measure="ratio")
    details: dict[str, Any] = {"requested_horizon_s": horizon_s, "reference": ref_label}
    rec = results.splits.get(split)
    label = horizon_label(horizon_s)
    horizon = None if rec is None else rec.horizon(label)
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
    details.update(horizon_s=horizon.seconds, clipped=horizon.clipped, hamiltonian_model=h_name,
                   hamiltonian_q_rmse=h_value, reference_model=r_name, reference_q_rmse=r_value)
    return Target(**base, value=ratio, details=details)


def _energy_target(split: str, rec: SplitResults, hnns: Sequence[str], plain: Sequence[str]) -> Target:
    """The energy-judged kind's relative energy error at the longest horizon (about 100 periods), with the plain
    models' beside it."""
    horizon = max(rec.horizons, key=lambda h: h.seconds)
    base = dict(name="hnn_energy_conservation", split=split, threshold=CONSERVATIVE_ENERGY_TARGET,
                measure="energy_error")
    details: dict[str, Any] = {"horizon_s": horizon.seconds, "reference": "relative energy error"}

    def error(name: str) -> float | None:
        entry = rec.models.get(name)
        return None if entry is None else entry.horizons[horizon.label].energy_error.median

    if not hnns:
        return Target(**base, reason="no hnn run", details=details)
    best = min(hnns, key=lambda n: math.inf if error(n) is None else error(n))
    drift = rec.models[best].horizons[horizon.label].learned_energy_drift
    details.update(hamiltonian_model=best, learned_energy_drift=None if drift is None else drift.median,
                   plain_energy_error={n: error(n) for n in plain})
    return Target(**base, value=error(best), details=details)


def targets(results: EvaluationResults) -> list[Target]:
    """Every target that applies to evaluated results (their own ``targets`` are not read).

    A conservative dataset is judged on energy conservation alone (and a paper-preset folder also
    on its own target); the accuracy target is the damped, actuated models'.
    """
    models, protocol = results.models, results.protocol
    structured = [n for n, m in models.items() if m.kind in having("physics_informed")]
    plain = [n for n, m in models.items() if m.kind in having("reference")]
    baseline = only("paper_baseline")
    nn = [n for n, m in models.items() if m.kind == baseline]
    out = []
    if not protocol.conservative:
        out += [_ratio_target(results, "hamiltonian_vs_plain", s, REFERENCE_HORIZON_S, structured, plain,
                              "best plain", TARGET_RATIO) for s in JUDGED_SPLITS]
    if protocol.paper:
        out += [_ratio_target(results, "paper_hamiltonian_vs_nn", s, PAPER_HORIZON_S, structured, nn,
                              str(baseline), PAPER_TARGET_RATIO) for s in JUDGED_SPLITS]
    if protocol.conservative:
        hnns = [n for n, m in models.items() if m.kind in having("energy_judged")]
        out += [_energy_target(split, rec, hnns, plain) for split, rec in results.splits.items()]
    return out


# ----------------------------------------------------------------------------- the benchmark's targets


def ratio_targets() -> tuple[tuple[str, str, str, float], ...]:
    """(name, learner, split, threshold) of the vs_plain set, as each kind declares them (``Kind.vs_plain``): the
    learner's median over seeds of its median q RMSE at REFERENCE_HORIZON_S over the best plain learner's
    (``plain_learners``)."""
    from pipeline.kinds import REGISTRY

    return tuple((t.name, name, t.split, t.bound) for name, kind in REGISTRY.items() for t in kind.vs_plain)


def first_order() -> tuple[str, ...]:
    """The first-order plain networks: a second reference beside the best plain learner, which may be a second-order
    one (q' exact, q'' an MLP: still no energy and no structure)."""
    return having("first_order")


IDENTIFIED_TARGET_PCT = 5.0  # the physical learner's separately identifiable parameters
BENCHMARK_ENERGY_TARGET = 1e-4  # conservative hnn, relative energy error after the whole trajectory
HNN_ENERGY_RATIO = 0.01  # hnn's energy error at least 100x below the best plain learner's

_NOT_BENCHMARKED = "not benchmarked"


def _inf(value: float | None) -> float:
    return math.inf if value is None else value


def plain_learners(rec: BenchmarkResults) -> tuple[str, ...]:
    """The benchmarked candidates for the best plain reference (``Kind.reference``)."""
    return tuple(k for k in rec.models if k in having("reference"))


def best_reference(rec: BenchmarkResults, split: str, label: str,
                   names: Sequence[str]) -> tuple[str | None, float | None]:
    """(learner, median over seeds of its q RMSE at ``label``) of the best among ``names`` on ``split``;
    (None, None) where none of them was benchmarked, a value of None where all diverged."""
    medians = {k: rec.models[k].q_rmse[split][label].median for k in names if k in rec.models}
    if not medians:
        return None, None
    best = min(medians, key=lambda k: _inf(medians[k]))
    return best, medians[best]


def _vs_plain(rec: BenchmarkResults) -> list[Target]:
    label = horizon_label(REFERENCE_HORIZON_S)
    out = []
    for name, kind, split, threshold in ratio_targets():
        base = dict(name=name, split=split, threshold=threshold, measure="ratio")
        details: dict[str, Any] = {"dataset": rec.dataset, "model": kind, "horizon_s": REFERENCE_HORIZON_S}
        if kind not in rec.models:
            out.append(Target(**base, reason=_NOT_BENCHMARKED, details=details))
            continue
        value = rec.models[kind].q_rmse[split][label].median
        best, reference = best_reference(rec, split, label, plain_learners(rec))
        old_best, old_reference = best_reference(rec, split, label, first_order())
        ratio = None if best is None or value is None else value / _inf(reference)
        old_ratio = None if old_best is None or value is None else value / _inf(old_reference)
        details.update(q_rmse=value, reference_model=best, reference_q_rmse=reference,
                       nn_node_model=old_best, nn_node_q_rmse=old_reference, ratio_vs_nn_node=old_ratio)
        out.append(Target(**base, value=ratio, details=details))
    return out


def _identified(rec: BenchmarkResults) -> list[Target]:
    physical = rec.models.get(only("identifies"))
    worst = None if physical is None else physical.identified_worst_pct
    return [Target("physical_identified", "train", IDENTIFIED_TARGET_PCT, "error_pct",
                   value=None if worst is None else worst.median,
                   reason=None if worst is not None else _NOT_BENCHMARKED, details={"dataset": rec.dataset})]


def _hnn_energy(rec: BenchmarkResults) -> list[Target]:
    energy = only("energy_judged")
    details: dict[str, Any] = {"dataset": rec.dataset, "model": energy}
    base = dict(name="hnn_energy_100_periods", split="test", threshold=BENCHMARK_ENERGY_TARGET,
                measure="energy_error")
    if energy not in rec.models:
        return [Target(**base, reason=_NOT_BENCHMARKED, details=details)]
    longest = rec.horizons[-1]
    details.update(horizon=longest, plain={k: m.energy_error["test"][longest].median
                                           for k, m in rec.models.items() if k in plain_learners(rec)})
    return [Target(**base, value=rec.models[energy].energy_error["test"][longest].median, details=details)]


def _hnn_energy_vs_plain(rec: BenchmarkResults) -> list[Target]:
    """The energy-judged kind's energy error after the whole trajectory over the best plain learner's."""
    energy = only("energy_judged")
    base = dict(name="hnn_vs_plain_mass_spring", split="test", threshold=HNN_ENERGY_RATIO, measure="ratio")
    details: dict[str, Any] = {"dataset": rec.dataset, "model": energy}
    if energy not in rec.models:
        return [Target(**base, reason=_NOT_BENCHMARKED, details=details)]
    longest = rec.horizons[-1]
    errors = {k: m.energy_error["test"][longest].median for k, m in rec.models.items()}
    plain = {k: v for k, v in errors.items() if k in plain_learners(rec) and v is not None}
    if not plain:
        return [Target(**base, reason="no plain learner benchmarked", details=details)]
    best = min(plain, key=plain.get)
    value = errors[energy] / plain[best] if errors[energy] is not None and plain[best] > 0 else None
    details.update(horizon=longest, energy_error=errors[energy], reference_model=best,
                   reference_energy_error=plain[best])
    return [Target(**base, value=value, details=details)]


# The target sets a benchmark's protocol can name (Protocol.judged_on), each judging one dataset.
BENCHMARK_TARGET_SETS: Mapping[str, Callable[[BenchmarkResults], list[Target]]] = {
    "vs_plain": _vs_plain, "identified": _identified, "hnn_energy": _hnn_energy,
    "hnn_energy_vs_plain": _hnn_energy_vs_plain,
}


def benchmark_targets(results: Sequence[BenchmarkResults]) -> list[Target]:
    """The targets of benchmarked datasets, each judged on the sets its protocol records
    (``protocol.judged_on``, in ``BENCHMARK_TARGET_SETS``' order), dataset by dataset in the order given.

    Raises:
        ValueError: a recorded set that is not in ``BENCHMARK_TARGET_SETS``.
    """
    out = []
    for rec in results:
        unknown = [s for s in rec.protocol.judged_on if s not in BENCHMARK_TARGET_SETS]
        if unknown:
            raise ValueError(f"{rec.dataset}: unknown target set(s) {unknown}: expected some of "
                             f"{list(BENCHMARK_TARGET_SETS)}")
        for name, judge in BENCHMARK_TARGET_SETS.items():
            if name in rec.protocol.judged_on:
                out += judge(rec)
    return out
