"""The evaluation's report: results.md and the README's results blocks, generated from results.json alone.

Nothing here computes a metric: every number comes from the records (``pipeline.records.results``)
exactly as ``results.json`` holds them (non-finite values are ``null`` there, None in the records,
and shown as ∞).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.data.dataset import TRUTH_NONE
from pipeline.evaluation.targets import (
    PAPER_HORIZON_S,
    REFERENCE_HORIZON_S,
    best_model,
    best_reference,
    first_order,
    having,
    plain_learners,
)
from pipeline.execution.progress import duration
from pipeline.records.results import (
    BenchmarkResults,
    EvaluationResults,
    Horizon,
    Identified,
    ModelInfo,
    Source,
    SplitResults,
    Spread,
    Summary,
    Target,
)
from pipeline.records.run import COMPLETED

RESULTS_JSON = "results.json"
RESULTS_MD = "results.md"
FIGURES_DIR = "figures"


def _g(x: Any) -> str:
    """A number for the report: 3 significant digits; ``None`` (non-finite in results.json) is ∞."""
    if x is None:
        return "∞"
    if isinstance(x, bool):
        return str(x)
    return f"{x:.3g}"


def _median(summary: Summary | None) -> str:
    """A summary's median; ``n/a`` where the metric does not apply."""
    return "n/a" if summary is None else _g(summary.median)


def _q_median(entry: Source | None, label: str) -> str:
    """A source's median q RMSE at horizon ``label``; ``n/a`` where it was not evaluated."""
    if entry is None or label not in entry.horizons:
        return "n/a"
    return _g(entry.horizons[label].q_rmse.median)


def _horizon_text(h: Horizon) -> str:
    text = f"{h.seconds:g} s"
    if h.clipped:
        text += f" (requested {h.requested_s:g} s, clipped to the trajectories)"
    if h.for_targets:
        text += " (added for the targets)"
    return text


def _horizon_head(h: Horizon) -> str:
    """A column's horizon: the requested value, with the clipped one in brackets."""
    return f"{h.requested_s:g} s" + (f" [{h.seconds:g} s]" if h.clipped else "")


def _split_table(split: str, rec: SplitResults, models: Mapping[str, ModelInfo],
                 reference: str = "MuJoCo (truth)") -> list[str]:
    """One split's table; ``reference`` names the row every error is measured against."""
    horizons = rec.horizons
    ref = next((h for h in horizons if h.requested_s == REFERENCE_HORIZON_S), horizons[-1])  # as _reference
    rl = ref.label
    rs = _horizon_head(ref)
    plain = [n for n, m in models.items() if m.kind in having("reference") and n in rec.models]
    best = best_model(rec, plain, rl) if plain else None
    head = (["model"] + [f"q RMSE {_horizon_head(h)} (rad)" for h in horizons]
            + [f"IQR {rs} (rad)", f"q MAE {rs} (rad)", f"p RMSE {rs} (N m s)", f"energy error {rs}",
               f"learned H drift {rs}", f"power residual {rs}", "one-step q' / p'"])
    if best is not None:
        head.append(f"ratio vs {best[0]} {rs}")
    lines = [f"## {split}", ""]
    kinds = ", ".join(f"{k} {v}" for k, v in sorted(rec.excitation.items()))
    lines += [f"{rec.trajectories} trajectories ({kinds}) of {rec.duration_s:g} s; "
              f"horizons {', '.join(_horizon_text(h) for h in horizons)}. Columns after the RMSEs are at {rs}.", ""]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    rows = [(n, e, False) for n, e in rec.models.items()] + [(n, e, True) for n, e in rec.floors.items()]
    for name, entry, is_floor in rows:
        at = entry.horizons[rl]
        cells = [f"floor: {name}" if is_floor else name]
        cells += [_q_median(entry, h.label) for h in horizons]
        cells += [_g(at.q_rmse.iqr), _median(at.q_mae), _median(at.p_rmse), _median(at.energy_error),
                  _median(at.learned_energy_drift), _median(at.power_residual)]
        cells.append(f"{_g(entry.one_step.qdot)} / {_g(entry.one_step.pdot)}" if entry.one_step else "n/a")
        if best is not None:
            value = at.q_rmse.median
            cells.append("n/a" if best[1] in (None, 0) else _g(None if value is None else value / best[1]))
        lines.append("| " + " | ".join(cells) + " |")
    truth = rec.truth.horizons.get(rl)
    cells = ([reference] + ["0"] * (len(horizons) + 4)
             + ["n/a", _median(None if truth is None else truth.power_residual), "n/a"])
    if best is not None:
        cells.append("0")
    lines += ["| " + " | ".join(cells) + " |", ""]
    diverged = [(n, e.horizons[rl].q_rmse.diverged) for n, e, _ in rows if e.horizons[rl].q_rmse.diverged]
    if diverged:
        lines += ["Diverged rollouts at " + rs + ": " + ", ".join(f"{n} {count}" for n, count in diverged)
                  + " (counted as ∞).", ""]
    lines += [f"Energy of the truth through the (q, p) -> (qpos, qvel) map against the recorded energy: "
              f"max relative mismatch {_g(rec.energy_mapping_mismatch)}.", ""]
    return lines


def _identified_table(identified: Mapping[str, Identified]) -> list[str]:
    lines = ["## Identified parameters", "",
             "In reduced coordinates only A^T X A is identifiable: the joints an equality ties together (the "
             "follower and the joint it follows) enter it only in combination, so their own values, flagged "
             "*combined*, are not separately identifiable; the reduced-matrix errors are the test. J is compared "
             "with M_ii at qpos0.", ""]
    for name, entry in identified.items():
        red = entry.reduced
        lines += [f"**{name}**: error of A^T M A {_g(red.M)} %, A^T K A {_g(red.K)} %, "
                  f"A^T D A {_g(red.D)} % (relative Frobenius).", "",
                  "| parameter | joint / coupling | MJCF | identified | error % | note |", "|---|---|---|---|---|---|"]
        for r in entry.parameters:
            err = "n/a" if r.error_pct is None else _g(r.error_pct)
            lines.append(f"| {r.parameter} ({r.unit}) | {r.element} | {r.true:.4g} | {_g(r.identified)} "
                         f"| {err} | {'combined' if r.dependent else ''} |")
        lines.append("")
    return lines


_TARGET_TITLES = {"hamiltonian_vs_plain": "Hamiltonian vs plain", "paper_hamiltonian_vs_nn": "paper: Hamiltonian vs nn"}


def _energy_target_text(t: Target) -> str:
    d = t.details
    plain = ", ".join(f"{n} {_g(v)}" for n, v in d["plain_energy_error"].items())
    own = f", its own H drifts {_g(d['learned_energy_drift'])}" if "learned_energy_drift" in d else ""
    return (f"{d['hamiltonian_model']} relative energy error {_g(t.value)} after {d['horizon_s']:g} s"
            f"{own} (target <= {t.threshold:g}); plain models: {plain or 'none'}")


def _target_line(t: Target) -> str:
    d = t.details
    if t.name == "hnn_energy_conservation":
        where = f"energy conservation, {t.split}"
        if t.status == "NOT EVALUATED":
            return f"- **NOT EVALUATED** ({where}): {t.reason}."
        return f"- **{t.status}** ({where}): {_energy_target_text(t)}."
    where = f"{_TARGET_TITLES.get(t.name, t.name)}, {t.split}, {d['requested_horizon_s']:g} s"
    if t.status == "NOT EVALUATED":
        return f"- **NOT EVALUATED** ({where}): {t.reason}."
    clipped = f" (clipped to {d['horizon_s']:g} s)" if d["clipped"] else ""
    ref = d["reference_model"] if d["reference"] == d["reference_model"] else f"{d['reference']} {d['reference_model']}"
    return (f"- **{t.status}** ({where}{clipped}): best Hamiltonian {d['hamiltonian_model']} "
            f"{_g(d['hamiltonian_q_rmse'])} rad vs {ref} {_g(d['reference_q_rmse'])} rad: "
            f"ratio {_g(t.value)} (target <= {t.threshold:g}).")


def _protocol_text(results: EvaluationResults) -> str:
    proto = results.protocol
    parts = [f"paper preset ({proto.paper_reason})"] if proto.paper else []
    if proto.conservative:
        parts.append("conservative data (free responses without dissipation, judged on energy conservation)")
    return "; ".join(parts) or "project"


def results_markdown(results: EvaluationResults) -> str:
    """The markdown report, generated from ``results.json``'s content alone.

    Args:
        results: an evaluation's record (``results.load`` of its results.json).

    Returns:
        The text of results.md.
    """
    ds, proto = results.dataset, results.protocol
    logged = ds.truth == TRUTH_NONE
    reference = "observed (recorded logs)" if logged else "MuJoCo (truth)"
    excitation = ", ".join(proto.excitation) if proto.excitation else "all kinds"
    splits = ", ".join(f"{s} ({r.trajectories} trajectories)" for s, r in results.splits.items())
    first = next(iter(results.splits.values()))
    lines = [f"# Evaluation of {results.runs_dir}", "",
             f"- dataset: `{ds.path}` ({ds.model_name}, sha256 `{ds.sha256[:12]}`), coordinates "
             f"{', '.join(ds.coordinates[:2])}, record interval {ds.dt:g} s",
             f"- splits: {splits}; excitation: {excitation}"
             + (f"; at most {proto.max_trajectories} per split" if proto.max_trajectories else ""),
             f"- horizons: {', '.join(_horizon_text(h) for h in first.horizons)}",
             "- models: " + ", ".join(f"{n}{'' if n == m.kind else ' (' + m.kind + ')'} "
                                      f"(best epoch {m.best_epoch})" for n, m in results.models.items()),
             f"- protocol: {_protocol_text(results)}", "",
             "Errors are medians over trajectories of each trajectory's RMSE over the horizon; IQR is that "
             "RMSE's interquartile range. Energy error is |H(pred) - H(truth)| / |H(truth)| at the horizon's end, "
             "with H MuJoCo's total energy. Learned H drift is the same for the model's own energy H_theta along its "
             "own rollout (conservative models: the integrator's drift; the others also dissipate and take "
             "input). Power residual is the RMS of dH/dt - q'^T tau_ext + q'^T B q' over the RMS of the truth's "
             "exchange power sqrt(dK/dt^2 + dV/dt^2), which is not ~0 when the truth conserves energy; the truth's "
             "own row is what soft constraints and finite differences leave. "
             "One-step is the RMSE of q' and p' over their standard deviation. Floors are MuJoCo itself with another "
             "integrator or a 1e-6 perturbed initial state. ∞: a diverged rollout."
             + (" Recorded logs: the truth is the observed q (with q' and p from it, see the notes), and there is no "
                "floor." if logged else ""), ""]
    for split, rec in results.splits.items():
        lines += _split_table(split, rec, results.models, reference)
    if results.identified:
        lines += _identified_table(results.identified)
    lines += ["## Targets", ""] + [_target_line(t) for t in results.targets] + [""]
    if results.notes:
        lines += ["## Notes", ""] + [f"- {n}" for n in results.notes] + [""]
    lines += ["## Figures", ""] + [f"- [{Path(f).stem}]({f})" for f in results.figures] + [""]
    return "\n".join(lines)


def readme_summary(results: EvaluationResults) -> str:
    """A short markdown block for the README: median q RMSE per model and split, and the targets.

    Generated from ``results.json`` alone, like ``results_markdown``.
    """
    name = Path(results.runs_dir).name
    lines = [f"**{name}** ({results.dataset.model_name}; `python -m pipeline evaluate --runs "
             f"{results.runs_dir}`; full report in `{results.runs_dir}/{RESULTS_MD}`)", ""]
    columns = [(split, h) for split, rec in results.splits.items() for h in rec.horizons
               if h.requested_s in (1.0, REFERENCE_HORIZON_S, PAPER_HORIZON_S)]
    lines += ["| model | " + " | ".join(f"{s} {_horizon_head(h)}" for s, h in columns) + " |",
              "|---|" + "---|" * len(columns)]
    for model in results.models:
        cells = [_q_median(results.splits[s].models.get(model), h.label) for s, h in columns]
        lines.append(f"| {model} | " + " | ".join(cells) + " |")
    for floor in next(iter(results.splits.values())).floors:
        cells = [_q_median(results.splits[s].floors.get(floor), h.label) for s, h in columns]
        lines.append(f"| floor: {floor} | " + " | ".join(cells) + " |")
    lines += ["", "Median over trajectories of the q RMSE (rad) over each horizon.", ""]
    for t in results.targets:
        if t.status == "NOT EVALUATED":
            lines.append(f"- {t.name} ({t.split}): NOT EVALUATED ({t.reason})")
            continue
        if t.name == "hnn_energy_conservation":
            lines.append(f"- {t.name} ({t.split}): **{t.status}**, {_energy_target_text(t)}")
            continue
        d = t.details
        lines.append(f"- {t.name} ({t.split}, {d['horizon_s']:g} s): **{t.status}**, "
                     f"{d['hamiltonian_model']} / {d['reference_model']} = {_g(t.value)} "
                     f"(target <= {t.threshold:g})")
    for run, ident in results.identified.items():
        red = ident.reduced
        lines.append(f"- {run}: identified A^T M A, A^T K A, A^T D A within {_g(red.M)} %, {_g(red.K)} %, "
                     f"{_g(red.D)} %; largest error of a separately identifiable parameter "
                     f"{_g(ident.worst_separable_pct)} %")
    return "\n".join(lines) + "\n"


def _range(spread: Spread) -> str:
    return f"{_g(spread.median)} [{_g(spread.min)}, {_g(spread.max)}]"


def _ratio(value: float | None, best: float | None) -> float | None:
    """``value`` over ``best``; None (∞) where either is non-finite or ``best`` is 0."""
    return None if value is None or not best else value / best


def benchmark_summary(results: BenchmarkResults, *, horizon: str = f"{REFERENCE_HORIZON_S:g}s") -> str:
    """The benchmark's block for one dataset: every learner's median q RMSE at ``horizon`` over its
    seeds (with their range), and its ratio to the best plain learner's (the second-order references included) and
    to the best of the first-order ones (``targets.first_order``)."""
    proto, models = results.protocol, results.models
    # Every time in the docs says what it was measured on; an older record does not say.
    where = ("" if results.machine is None else f"; {duration(results.seconds)} on {results.machine.describe()}, "
             f"the runs it found finished not counted")
    lines = [f"**{results.dataset}** (benchmark: {proto.seeds} seeds per learner, setting chosen on val among "
             f"{len(proto.lr_factors)} learning rates and the multi-step loss; at most "
             f"{proto.max_steps} steps, plateau stopping{where})", ""]
    head = ["learner", "setting", "steps", "stopped", "train s"]
    plain = plain_learners(results)
    best: dict[str, tuple[str | None, float | None]] = {}
    old: dict[str, float | None] = {}
    for split in results.splits:
        best[split] = best_reference(results, split, horizon, plain)
        old[split] = best_reference(results, split, horizon, first_order())[1]
        head += [f"{split} {horizon} q RMSE: median [range]", f"{split} x best plain ({best[split][0]})",
                 f"{split} x best of {', '.join(first_order())}"]
    # Free responses of a conservative system are judged on energy after their whole length.
    longest = results.horizons[-1]
    head += [f"test energy error at {longest}: median [range]", f"own H drift at {longest}"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, m in models.items():
        plateaus = sum(s.startswith("plateau") for s in m.stopped)  # COMPLETED: the step cap
        cells = [name, m.setting, f"{int(np.median(m.steps))}", f"plateau {plateaus}/{len(m.stopped)}",
                 f"{np.median(m.seconds):.0f}"]
        for split in results.splits:
            spread = m.q_rmse[split][horizon]
            cells += [_range(spread), _g(_ratio(spread.median, best[split][1])),
                      _g(_ratio(spread.median, old[split]))]
        drift = (m.learned_energy_drift or {}).get("test", {}).get(longest)
        cells += [_range(m.energy_error["test"][longest]), _range(drift) if drift else "-"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n" + _cap_line(results)


def _cap_line(results: BenchmarkResults) -> str:
    """Which learners' seeds ended on the step cap rather than on a plateau: a comparison of equal budgets there,
    not of converged models."""
    every, some = [], []
    for name, m in results.models.items():
        capped = sum(s == COMPLETED for s in m.stopped)
        if capped and capped == len(m.stopped):
            every.append(name)
        elif capped:
            some.append(f"{name} ({capped}/{len(m.stopped)})")
    return (f"\nOn the {results.protocol.max_steps}-step cap, not on a plateau: in every seed "
            f"{', '.join(every) or 'none'}; in some {', '.join(some) or 'none'}.\n")


# What a benchmark dataset judged on energy is judged on (``Protocol.judged_on``): its headline row is
# the energy after the whole trajectory, not the accuracy at the reference horizon.
ENERGY_JUDGEMENTS = ("hnn_energy", "hnn_energy_vs_plain")


def _short_range(spread: Spread, scale: float | None) -> str:
    """``median [min, max]`` of a spread divided by ``scale`` (None: as it is), to 2 significant digits."""
    def f(x: float | None) -> str:
        if x is None or scale in (None, 0):
            return "∞" if x is None else "n/a"
        ratio = x / scale
        return f"{ratio:,.0f}" if abs(ratio) >= 100 else f"{ratio:.2g}"  # 770, not 7.7e+02

    return f"{f(spread.median)} [{f(spread.min)}, {f(spread.max)}]"


def benchmark_headline(results: Sequence[BenchmarkResults], *, split: str = "test",
                       horizon: str = f"{REFERENCE_HORIZON_S:g}s") -> str:
    """The README's answer: per benchmarked system, each learner's median over seeds of its ``horizon``
    q RMSE on ``split`` over the best plain reference's (with the seeds' range), and for the systems
    judged on energy, hnn's energy error after the whole trajectory against the best plain learner's.

    Generated from the benchmark records alone, like ``benchmark_summary``.
    """
    accuracy = [r for r in results if not set(r.protocol.judged_on) & set(ENERGY_JUDGEMENTS)]
    energy = [r for r in results if set(r.protocol.judged_on) & set(ENERGY_JUDGEMENTS)]
    lines: list[str] = []
    if accuracy:
        learners = list(dict.fromkeys(k for r in accuracy for k in r.models))
        lines += [f"| system | best plain learner: {split} {horizon} q RMSE (rad) | "
                  + " | ".join(f"{k} / best plain" for k in learners) + " |",
                  "|---|---|" + "---|" * len(learners)]
        for r in accuracy:
            best, scale = best_reference(r, split, horizon, plain_learners(r))
            best = best if scale is not None else None
            cells = [f"**{r.dataset}**", f"{_g(scale)} ({best})" if best else "n/a"]
            cells += [_short_range(r.models[k].q_rmse[split][horizon], scale) if k in r.models else "-"
                      for k in learners]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    if energy:
        judged = next(iter(having("energy_judged")), None)
        lines += [f"| conservative system | after | {judged}'s relative energy error | best plain learner's | "
                  f"{judged} / best plain |", "|---|---|---|---|---|"]
        for r in energy:
            longest = r.horizons[-1]
            plain = {k: m.energy_error[split][longest].median for k, m in r.models.items()
                     if k in plain_learners(r) and m.energy_error[split][longest].median is not None}
            best = min(plain, key=plain.get) if plain else None
            hnn = r.models.get(judged)
            own = hnn.energy_error[split][longest] if hnn is not None else None
            cells = [f"**{r.dataset}**", longest, _range(own) if own else "-",
                     f"{_g(plain[best])} ({best})" if best else "n/a",
                     _g(own.median / plain[best]) if own is not None and own.median is not None and best else "n/a"]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    proto = results[0].protocol
    lines.append(f"Median over {proto.seeds} seeds [their range]; each learner's setting chosen on val by the "
                 f"same search, at most {proto.max_steps} gradient steps.")
    return "\n".join(lines) + "\n"


def benchmark_targets_summary(results: Sequence[BenchmarkResults]) -> str:
    """The benchmark's targets (``targets.benchmark_targets``, on the sets each dataset's protocol
    names) as README lines."""
    from pipeline.evaluation.targets import benchmark_targets

    second = ", ".join(k for k in having("reference") if k not in first_order())  # the references of second order
    lines = [f"Targets (median over seeds; ratios at {REFERENCE_HORIZON_S:g} s against the best plain learner, "
             f"{second} included, and in brackets against the best of {' and '.join(first_order())}):", ""]
    for t in benchmark_targets(results):
        d = t.details
        where = ", ".join(str(x) for x in (d.get("dataset"), t.split) if x)
        if t.status == "NOT EVALUATED":
            lines.append(f"- {t.name} ({where}): NOT EVALUATED ({t.reason})")
        elif t.measure == "ratio":
            old = (f" [{d['model']} / {d['nn_node_model']} = {_g(d['ratio_vs_nn_node'])}]"
                   if d.get("nn_node_model") else "")
            lines.append(f"- {t.name} ({where}): **{t.status}**, {d['model']} / {d['reference_model']} = "
                         f"{_g(t.value)}{old} (target <= {t.threshold:g})")
        else:
            lines.append(f"- {t.name} ({where}): **{t.status}**, {t.measure} {_g(t.value)} "
                         f"(target <= {t.threshold:g})")
    return "\n".join(lines) + "\n"
