"""How much data does structure save? The benchmark's protocol at several training-set sizes (``make sweep``).

For each dataset, the train split is cut to its first ``fraction`` of trajectories (the plan draws
each trajectory's excitation at random, so these are random, nested subsets) while val, test and
test_ood stay whole; at each size every learner gets the benchmark's own search, seeds and budget
(``benchmark.run_dataset``). The whole split's size is the benchmark itself: its folder
(``benchmark/<dataset>/``) is shared, so a finished ``make benchmark`` is not trained again.

``<out>/<dataset>/results.json`` holds, per learner and size, the spread over seeds of each seed's
median 5 s q RMSE on test and test_ood, with the targets judged at each size; ``sweep.png`` beside it
draws them against the number of training trajectories.
"""

from __future__ import annotations

import dataclasses
import datetime
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from pipeline.benchmarks.benchmark import run_dataset
from pipeline.benchmarks.protocol import Protocol
from pipeline.data.dataset import Dataset
from pipeline.evaluation.metrics import horizon_label
from pipeline.evaluation.report import RESULTS_JSON
from pipeline.evaluation.targets import (
    JUDGED_SPLITS,
    REFERENCE_HORIZON_S,
    best_reference,
    having,
    learned_energies,
    plain_learners,
)
from pipeline.execution.local import Mapper, local_map
from pipeline.files import atomic_path
from pipeline.records.results import BenchmarkProtocol, Target, load
from pipeline.records.run import Machine
from pipeline.records.sweep import SWEEP_SCHEMA, Best, SweepModel, SweepRecord, SweepSize

FRACTIONS = (1 / 16, 1 / 4, 1.0)
# (name, learners, fractions it applies at (None: every size), threshold) on test: the best of the
# learners' median over the best plain learner's. The learners are the kinds' data: the learned energies, handed
# no physical parameters, and the kind that identifies them.
SWEEP_TARGETS = (("neural_structured_at_1/16", learned_energies(), (1 / 16,), 0.5),
                 ("physical_at_every_size", having("identifies"), None, 0.2))
SWEEP_TARGET_NAMES = tuple(name for name, *_ in SWEEP_TARGETS)


def sizes(total: int, fractions: Sequence[float]) -> list[int]:
    """Training trajectories per fraction of ``total``: at least 1 each, distinct, ascending."""
    if total < 1 or not fractions or min(fractions) <= 0 or max(fractions) > 1:
        raise ValueError(f"expected fractions in (0, 1] of at least 1 trajectory, got {fractions} of {total}")
    return sorted({max(1, round(total * f)) for f in fractions})


def run_sweep(data: Path, out: Path, full: Path, protocol: Protocol, fractions: Sequence[float] = FRACTIONS, *,
              judged_on: Sequence[str] = (), progress: Callable[[str], None] | None = None,
              mapper: Mapper = local_map) -> SweepRecord:
    """The sweep on one dataset: the protocol at each size, then ``out/results.json`` and ``out/sweep.png``.

    Args:
        data: the dataset.
        out: this dataset's sweep folder (a size of k trajectories is trained in ``out/<k>traj/``).
        full: the folder of the benchmark on the whole train split (the largest size).
        protocol: the benchmark's protocol; its ``train_trajectories`` is set per size.
        judged_on: the sweep targets (``SWEEP_TARGET_NAMES``) this dataset is judged on, recorded.
    """
    unknown = [t for t in judged_on if t not in SWEEP_TARGET_NAMES]
    if unknown:
        raise ValueError(f"unknown sweep target(s) {unknown}: expected some of {list(SWEEP_TARGET_NAMES)}")
    t0 = time.perf_counter()
    total = Dataset(data).trajectories("train")
    done = []
    for k in sizes(total, fractions):
        folder = full if k == total else out / f"{k}traj"
        sized = dataclasses.replace(protocol, train_trajectories=0 if k == total else k)
        (progress or (lambda _: None))(f"{data}: {k} of {total} training trajectories")
        run_dataset(data, folder, sized, progress=progress, mapper=mapper)
        done.append(SweepSize(k, k / total, str(folder / RESULTS_JSON)))
    record = aggregate(Path(data).stem, total, protocol, done, time.perf_counter() - t0, tuple(judged_on))
    out.mkdir(parents=True, exist_ok=True)
    record.write(out / RESULTS_JSON)
    figure(record, out / "sweep.png")
    return record


def aggregate(dataset: str, total: int, protocol: Protocol, done: Sequence[SweepSize], seconds: float,
              judged_on: tuple[str, ...] = ()) -> SweepRecord:
    """The sweep's record: per learner and size, the spreads over seeds at the reference horizon."""
    label = horizon_label(REFERENCE_HORIZON_S)
    benchmarks = [load(Path(s.results)) for s in done]
    families: dict[str, str] = {}
    spreads: dict[str, dict[str, list]] = {}
    for rec in benchmarks:
        for kind, m in rec.models.items():
            families.setdefault(kind, m.family)
            for split in JUDGED_SPLITS:
                spreads.setdefault(kind, {s: [] for s in JUDGED_SPLITS})[split].append(m.q_rmse[split][label])
    best = {split: tuple(Best(*best_reference(r, split, label, plain_learners(r))) for r in benchmarks)
            for split in JUDGED_SPLITS}
    models = {kind: SweepModel(family=families[kind], q_rmse={s: tuple(v) for s, v in by_split.items()})
              for kind, by_split in spreads.items()}
    record = SweepRecord(
        schema_version=SWEEP_SCHEMA, dataset=dataset, horizon=label,
        created_utc=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"), seconds=seconds,
        protocol=BenchmarkProtocol(**protocol.to_dict()), judged_on=tuple(judged_on), train_trajectories_total=total,
        sizes=tuple(done), best_plain=best, models=models, targets=(), machine=Machine.here())
    return dataclasses.replace(record, targets=tuple(sweep_targets(record)))


def sweep_targets(record: SweepRecord) -> list[Target]:
    """The sweep's targets on test (``SWEEP_TARGETS``) that the record says it is judged on (never read from
    the dataset's name)."""
    out = []
    fractions = [s.fraction for s in record.sizes]
    for name, kinds, at, threshold in SWEEP_TARGETS:
        if name not in record.judged_on:
            continue
        present = [k for k in kinds if k in record.models]
        for index, fraction in enumerate(fractions):
            if at is not None and not any(math.isclose(fraction, f, rel_tol=0.2) for f in at):
                continue
            k = record.sizes[index].trajectories
            reference = record.best_plain["test"][index]
            details = {"dataset": record.dataset, "trajectories": k, "reference_model": reference.model,
                       "reference_q_rmse": reference.q_rmse}
            if not present or reference.model is None:
                out.append(Target(name, "test", threshold, "ratio", reason="not benchmarked", details=details))
                continue
            values = {kind: record.median(kind, "test", index) for kind in present}
            model = min(values, key=lambda kind: math.inf if values[kind] is None else values[kind])
            ref = math.inf if reference.q_rmse is None else reference.q_rmse
            ratio = None if values[model] is None else values[model] / ref
            out.append(Target(name, "test", threshold, "ratio", value=ratio,
                              details={**details, "model": model, "q_rmse": values[model]}))
    return out


def wins(record: SweepRecord, split: str = "test") -> dict[str, list[tuple[int, float]]]:
    """{learner not a plain reference: [(trajectories, ratio to the best plain median)] where it beats it}."""
    out: dict[str, list[tuple[int, float]]] = {}
    for kind in record.models:
        if kind in having("reference"):
            continue
        out[kind] = []
        for index, size in enumerate(record.sizes):
            value, ref = record.median(kind, split, index), record.best_plain[split][index].q_rmse
            if value is not None and (ref is None or value < ref):
                out[kind].append((size.trajectories, 0.0 if ref is None else value / ref))
    return out


def summary_line(record: SweepRecord) -> str:
    """One line per dataset for the README: at which sizes each structured model beats the best plain one."""
    ks = ", ".join(str(s.trajectories) for s in record.sizes)
    parts = []
    for kind, won in wins(record).items():
        if won:
            parts.append(f"{kind} at " + ", ".join(f"{k} ({r:.2g}x)" for k, r in won))
        else:
            parts.append(f"{kind} at none")
    return (f"- **{record.dataset}** ({ks} of {record.train_trajectories_total} training trajectories; test "
            f"{record.horizon} q RMSE, median over seeds, over the best plain learner's at the same size): "
            + "; ".join(parts) + ".")


def figure(record: SweepRecord, path: Path) -> None:
    """5 s q RMSE against training trajectories per learner (median over seeds, the seeds' range as a band),
    test and test_ood side by side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    ks = [s.trajectories for s in record.sizes]
    fig, axes = plt.subplots(1, len(JUDGED_SPLITS), figsize=(10, 4), sharey=True, constrained_layout=True)
    for ax, split in zip(axes, JUDGED_SPLITS, strict=True):
        for kind, m in record.models.items():
            spreads = m.q_rmse[split]
            med = [math.nan if s.median is None else s.median for s in spreads]
            lo = [math.nan if s.min is None else s.min for s in spreads]
            hi = [math.nan if s.max is None else s.max for s in spreads]
            style = "--" if kind in having("reference") else "-"
            (line,) = ax.plot(ks, med, style, marker="o", label=kind)
            ax.fill_between(ks, lo, hi, color=line.get_color(), alpha=0.15, linewidth=0)
        ax.set(xscale="log", yscale="log", xlabel="training trajectories", title=f"{record.dataset}: {split}")
        ax.set_xticks(ks, [str(k) for k in ks])
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())  # the sizes alone, not 4x10^0
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel(f"{record.horizon} q RMSE (rad), median over seeds")
    axes[-1].legend(fontsize=8, loc="best")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)


def sweep_block(records: Sequence[SweepRecord]) -> str:
    """The README's lines: each dataset's wins, then every target's verdict."""
    lines = [summary_line(r) for r in records]
    for r in records:
        for t in sweep_targets(r):
            d = t.details
            what = (f"{d['model']} / {d['reference_model']} = {t.value:.3g}" if t.value is not None
                    else t.reason or "diverged")
            lines.append(f"- {t.name} ({r.dataset}, {d['trajectories']} trajectories): **{t.status}**, {what} "
                         f"(target <= {t.threshold:g})")
    return "\n".join(lines) + "\n"
