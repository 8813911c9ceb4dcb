"""The knowledge ladder: every learner, in the order of what it is given, under three data conditions.

Rows (``RUNGS``): nothing (nn, node, accel); energy structure (hnn, phnn, structured); the topology
(physical); the nominal MJCF (sysid, residual). Columns (``CONDITIONS``): exact labels on the nominal
model, noisy q only on the nominal model, noisy q only on a plant that is not its nominal model; then the
ablation of free window starts (both noisy columns again from the smoother's starts) and the plant with its
tendons' slack declared to sysid. ``run_data_ladder`` runs the noisy column and its ablation on one dataset of
observations instead (``DATA_CONDITIONS``: a user's imported logs).

Each condition is the benchmark's protocol (``benchmark.run_dataset``: the same learning-rate search on val
and budget for every torch learner, several seeds) run on its dataset with its observations, the nominal
MJCF as the prior: the kind that fits it (sysid) is fitted once, and the residual starts from its fit. On
exact labels, the learners that take no prior are the benchmark's own folder (``full``, shared with ``make
benchmark`` and ``make sweep``), so each setting has one number everywhere. Each cell is the 5 s q RMSE
against the exact truth, median and range over the seeds, and its ratio to the best plain learner's median
in the same condition. ``ladder.json`` holds the cells, MuJoCo's own floors (from the start each model
estimates over the observed prefix, and from the smoother's), the fit's parameter errors and the targets.
"""

from __future__ import annotations

import dataclasses
import datetime
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from pipeline.benchmarks.benchmark import run_dataset
from pipeline.benchmarks.protocol import Protocol
from pipeline.data.dataset import Dataset
from pipeline.evaluation.metrics import horizon_label
from pipeline.evaluation.report import RESULTS_JSON
from pipeline.evaluation.targets import JUDGED_SPLITS, REFERENCE_HORIZON_S
from pipeline.execution.local import Mapper, local_map
from pipeline.kinds import REGISTRY
from pipeline.records.ladder import LADDER_SCHEMA, Cell, Condition, Fitted, LadderRecord, Rung, Seconds
from pipeline.records.results import BenchmarkProtocol, BenchmarkResults, Target, load
from pipeline.records.run import RUN_JSON, Machine, read_run
from pipeline.sim.floors import FROM_ESTIMATE, FROM_SMOOTHER

LADDER_JSON = "ladder.json"
# One rung per thing a kind is given beside the data (``Kind.given``), in the order the registry first meets each.
RUNGS = tuple(Rung(given, REGISTRY.where(lambda k, g=given: k.given == g))
              for given in dict.fromkeys(k.given for k in REGISTRY.values()))
LADDER_KINDS = tuple(k for rung in RUNGS for k in rung.learners)
# The learners the ladder's own targets compare: the fitted MJCF and the residual on top of it.
FIT = REGISTRY.where(lambda k: k.fits_prior)[0]
RESIDUAL = REGISTRY.where(lambda k: k.takes_prior and not k.fits_prior)[0]
HORIZON = horizon_label(REFERENCE_HORIZON_S)
CONDITIONS = (
    Condition("exact_nominal", "exact labels, nominal model", "nominal", "exact"),
    Condition("q_nominal", "noisy q only, nominal model", "nominal", "q"),
    Condition("q_plant", "noisy q only, the plant", "plant", "q"),
    # The ablation of free window starts: the same noisy conditions with every window of the learners that take
    # no prior started from the smoother's estimate (the MJCF rung's starts are the prior's own fits).
    Condition("q_nominal_smoothed", "noisy q only, nominal model, smoother's window starts", "nominal", "q",
              window_starts="smoothed"),
    Condition("q_plant_smoothed", "noisy q only, the plant, smoother's window starts", "plant", "q",
              window_starts="smoothed"),
    # What a researcher who knows the finger's tendons can go slack declares (the plant's slack, not its value):
    # does it move the fit toward the floor?
    Condition("q_plant_slack", f"noisy q only, the plant, its tendons' slack declared to {FIT}", "plant", "q",
              declared={FIT: {"slack": "flexor,extensor"}}),
)
EXACT, NOMINAL, PLANT, NOMINAL_SMOOTHED, PLANT_SMOOTHED, PLANT_SLACK = (c.name for c in CONDITIONS)
TRUTH, OBSERVED = "the exact truth", "the observed q"  # what the cells are judged against
# A ladder on one dataset of observations (``ladder --data``: a user's own logs, imported): its noisy q, and the
# same from the smoother's window starts.
DATA_CONDITIONS = (
    Condition("q_data", "noisy q only, the data", "data", "q"),
    Condition("q_data_smoothed", "noisy q only, the data, smoother's window starts", "data", "q",
              window_starts="smoothed"),
)


def _with(protocol: Protocol, kinds: Sequence[str], **fields: Any) -> Protocol:
    return dataclasses.replace(protocol, learners=tuple(kinds), **fields)


def run_condition(cond: Condition, data: Path, root: Path, protocol: Protocol, *, full: Path | None,
                  progress: Callable[[str], None], mapper: Mapper = local_map,
                  settings: Mapping[str, str] | None = None) -> list[BenchmarkResults]:
    """One column: the benchmark's protocol on its dataset, its observations and the prior; on exact labels the
    learners that take no prior in the benchmark's own folder ``full``. Returns each folder's record.

    Args:
        settings: each learner's setting chosen by another column (an ablation's free one): those learners are
            trained at it, not searched again.
    """
    say = lambda text: progress(f"{cond.name}: {text}")  # noqa: E731
    kinds = protocol.learners
    if cond.observations == "exact" and full is not None:
        shared = [k for k in kinds if not REGISTRY[k].takes_prior]
        mine = [k for k in kinds if REGISTRY[k].takes_prior]
        out = [_benchmark(data, full, _shared(protocol, shared), say, mapper)] if shared else []
        if mine:
            out.append(run_dataset(data, root, _with(protocol, mine, observations=cond.observations, judged_on=()),
                                   progress=say, mapper=mapper))
        return out
    if cond.declared is not None:
        kinds = tuple(k for k in kinds if k in cond.declared)
        if not kinds:
            return []
        fixed = tuple((k, (*dict(protocol.overrides).get(k, ()), *cond.declared[k].items())) for k in kinds)
        protocol = dataclasses.replace(protocol, overrides=tuple((k, v) for k, v in protocol.overrides
                                                                 if k not in kinds) + fixed)
    if cond.window_starts is not None:
        kinds = tuple(k for k in kinds if _starts_windows(k))
        if not kinds:
            return []
        fixed = tuple((k, (*dict(protocol.overrides).get(k, ()), ("window_starts", cond.window_starts)))
                      for k in kinds)
        protocol = dataclasses.replace(protocol, overrides=tuple((k, v) for k, v in protocol.overrides
                                                                 if k not in kinds) + fixed)
    given = tuple((k, v) for k, v in (settings or {}).items() if k in kinds and REGISTRY[k].tunable)
    proto = _with(protocol, kinds, observations=cond.observations, judged_on=(), settings=given)
    return [run_dataset(data, root, proto, progress=say, mapper=mapper)]


def free_column(cond: Condition, conditions: Sequence[Condition]) -> Condition | None:
    """The column an ablation of the window starts is measured against: the same dataset and observations from
    free starts, before it in ``conditions``; None for a column that ablates nothing."""
    if cond.window_starts is None:
        return None
    return next(c for c in conditions if c.dataset == cond.dataset and c.observations == cond.observations
                and c.window_starts is None and c.declared is None)


def _starts_windows(kind: str) -> bool:
    """A learner that takes no prior and whose training windows start where --window-starts says."""
    return not REGISTRY[kind].takes_prior and "window_starts" in REGISTRY[kind].option_names()


def _shared(protocol: Protocol, kinds: Sequence[str]) -> Protocol:
    """The benchmark's own protocol for ``kinds`` on exact labels: no prior, only their own overrides."""
    return _with(protocol, kinds, observations="exact", prior=None,
                 overrides=tuple((k, v) for k, v in protocol.overrides if k in kinds))


def _benchmark(data: Path, full: Path, protocol: Protocol, say: Callable[[str], None],
               mapper: Mapper) -> BenchmarkResults:
    """The benchmark's record in ``full``, as ``make benchmark`` wrote it where it holds these learners under this
    protocol (the folder is not rewritten under the ladder's name); otherwise the protocol run there."""
    path = full / RESULTS_JSON
    if path.is_file():
        record = load(path)
        if isinstance(record, BenchmarkResults) and set(protocol.learners) <= set(record.models) and \
                _same_budget(record.protocol, BenchmarkProtocol(**protocol.to_dict())):
            return record
    return run_dataset(data, full, protocol, progress=say, mapper=mapper)


def _same_budget(a: BenchmarkProtocol, b: BenchmarkProtocol) -> bool:
    """The same search, seeds, budget, evaluation and observations (the learners and target sets aside; a record
    written before observations were recorded trained on exact labels)."""
    def budget(p: BenchmarkProtocol) -> BenchmarkProtocol:
        return dataclasses.replace(p, learners=(), judged_on=(), overrides={}, workers=0,
                                   observations=p.observations or "exact")

    return budget(a) == budget(b)


def _floor(results: Sequence[BenchmarkResults], split: str, name: str = FROM_ESTIMATE) -> float | None:
    """MuJoCo itself from an estimated state (conditions on observations), or None."""
    if not results:
        return None
    floors = load(Path(results[0].seed_results[0])).splits[split].floors  # the same in every seed folder
    return floors[name].horizons[HORIZON].q_rmse.median if name in floors else None


def _parameter_errors(fit_dir: Path, truth_xml: str) -> dict[str, float]:
    """Each fitted parameter's relative error against the MJCF the data was made with (%)."""
    spec = mujoco.MjSpec.from_string(truth_xml)
    out = {}
    for p in read_run(fit_dir).fit.parameters:
        value = getattr(getattr(spec, p.element)(p.of), p.attribute)
        true = float(value[0] if np.ndim(value) else value)
        if true != 0:
            out[p.name] = 100 * abs(p.value / true - 1)
    return out


def _ratio(a: float | None, b: float | None) -> float | None:
    """a / b; inf over a reference of 0 (sysid on exact labels is exact); None where either has no number."""
    if a is None or b is None:
        return None
    return a / b if b != 0 else (np.inf if a > 0 else 1.0)


def _finite(value: float | None) -> float | None:
    return value if value is None or np.isfinite(value) else None


def table(conditions: Mapping[str, Sequence[BenchmarkResults]]) -> dict[str, dict[str, dict[str, Cell | None]]]:
    """The ladder's cells: {condition: {split: {kind: Cell}}}, the ratio to the best plain learner's median in
    the same condition and split."""
    out: dict[str, dict[str, dict[str, Cell | None]]] = {}
    for name, records in conditions.items():
        models = {k: m for r in records for k, m in r.models.items()}
        out[name] = {}
        for split in JUDGED_SPLITS:
            spreads = {k: models[k].q_rmse[split][HORIZON] for k in LADDER_KINDS
                       if k in models and split in models[k].q_rmse}
            plain = [s.median for k, s in spreads.items() if REGISTRY[k].reference and s.median is not None]
            best = min(plain) if plain else None
            out[name][split] = {k: None if k not in spreads else
                                Cell(spreads[k].median, spreads[k].min, spreads[k].max,
                                     _finite(_ratio(spreads[k].median, best))) for k in LADDER_KINDS}
    return out


def _target(name: str, split: str, what: str, value: float | None, threshold: float, ran: bool = True) -> Target:
    """A verdict on the value: not evaluated where a learner it compares was not in the ladder; an infinite
    ratio (over a reference of 0) is not finite, so it misses."""
    details = {"what": what}
    if not ran:
        return Target(name, split, threshold, "value", reason="not in the ladder", details=details)
    return Target(name, split, threshold, "value", value=_finite(value), details=details)


def _residual_vs_fit(cells: Mapping[str, Any], cond: Condition, split: str) -> Target:
    """The residual never worse than its prior, in one column."""
    here = cells[cond.name][split]
    ran = here[RESIDUAL] is not None and here[FIT] is not None
    return _target(f"{RESIDUAL}_vs_{FIT} {cond.name}", split, f"{RESIDUAL} over {FIT} alone, {cond.label}",
                   _ratio(here[RESIDUAL].median, here[FIT].median) if ran else None, 1.0, ran)


def targets(cells: Mapping[str, Any], floors: Mapping[str, Mapping[str, float | None]],
            fit_errors: Mapping[str, float],
            smoother_floors: Mapping[str, Mapping[str, float | None]] | None = None) -> list[Target]:
    """The ladder's targets (noise sigma_q as the datasets were made), each judged on its number."""
    out = [_target(f"{FIT}_parameters", "train", f"{FIT} on the nominal model from noisy q: the worst fitted "
                   "parameter's error (%)", max(fit_errors.values()) if fit_errors else None, 2.0,
                   cells[NOMINAL]["test"][FIT] is not None)]
    median = lambda c: None if c is None else c.median  # noqa: E731
    structured = [k for k in LADDER_KINDS if REGISTRY[k].physics_informed]  # judged against the plain ones
    for split in JUDGED_SPLITS:
        exact, nominal, plant = cells[EXACT][split], cells[NOMINAL][split], cells[PLANT][split]
        out.append(_target(f"{FIT}_vs_floor", split, f"{FIT} on the nominal model from noisy q over MuJoCo from the "
                           "same estimated state", _ratio(median(nominal[FIT]), floors[NOMINAL][split]), 3.0,
                           nominal[FIT] is not None))
        ran = plant[RESIDUAL] is not None and plant[FIT] is not None
        floor, fit, res = floors[PLANT][split], median(plant[FIT]), median(plant[RESIDUAL])
        gap = None if None in (floor, fit, res) else _ratio(res - floor, fit - floor)
        out.append(_target(f"{RESIDUAL}_closes_the_gap", split, f"{RESIDUAL} on the plant: its excess over the "
                           f"floor over {FIT}'s", gap, 0.5, ran))
        out.append(_target(f"{RESIDUAL}_vs_floor", split, f"{RESIDUAL} on the plant over MuJoCo with the plant itself, "
                           "from the same start estimator", _ratio(res, floor), 1.5, ran))
        for cond in (c for c in CONDITIONS if c.window_starts is None and c.declared is None):
            out.append(_residual_vs_fit(cells, cond, split))
        declared = cells[PLANT_SLACK][split][FIT] if PLANT_SLACK in cells else None
        out.append(_target("declared_slack_vs_floor", split, f"{FIT} on the plant with its tendons' slack declared "
                           "over MuJoCo with the plant itself, from the same start estimator",
                           _ratio(median(declared), floors[PLANT][split]), 1.2, declared is not None))
        for cond in (NOMINAL, PLANT):
            smoother = (smoother_floors or {}).get(cond, {}).get(split)
            out.append(_target(f"start_estimate_floor {cond}", split, "MuJoCo's floor from the start each model "
                               "estimates over the observed prefix over the floor from the smoother's",
                               _ratio(floors[cond][split], smoother), 0.5, smoother is not None))
        out.append(_target(f"{RESIDUAL}_vs_plain", split, f"{RESIDUAL} on the plant over the best plain learner",
                           None if plant[RESIDUAL] is None else plant[RESIDUAL].ratio, 0.2,
                           plant[RESIDUAL] is not None))
        # A kind given the MJCF is exact on exact labels of its own model (a fit of zero error): no ratio to take.
        for kind in (k for k in LADDER_KINDS if not REGISTRY[k].takes_prior):
            out.append(_target(f"q_only_vs_exact {kind}", split, f"{kind} trained on noisy q over itself on exact "
                               f"labels, nominal model", _ratio(median(nominal[kind]), median(exact[kind])), 2.0,
                               nominal[kind] is not None and exact[kind] is not None))
        best = {c: min((cells[c][split][k].ratio for k in structured if cells[c][split][k] is not None
                        and cells[c][split][k].ratio is not None), default=None) for c in (EXACT, NOMINAL)}
        out.append(_target("structured_under_noise", split, "the best structured model's ratio to the best plain, "
                           "noisy q over exact labels (nominal model)", _ratio(best[NOMINAL], best[EXACT]), 1.0))
    return out


def run_ladder(nominal: Path, plant: Path, prior: Path, out: Path, protocol: Protocol, *, full: Path | None = None,
               progress: Callable[[str], None] | None = None, mapper: Mapper = local_map) -> LadderRecord:
    """Every condition, then ``out/ladder.json``: the cells, the floors, the fit's parameter errors, the targets.

    Args:
        protocol: the benchmark's protocol; its learners, observations and prior are set per condition (the
            prior's fitting kind's budget comes through its ``overrides``).
        full: the benchmark's folder, whose ``<dataset>/`` holds the exact-label learners (None: trained here).
    """
    data = {"nominal": Path(nominal), "plant": Path(plant)}

    def judged(cells, floors, smoother, fitter, out):
        errors: dict[str, float] = {}
        if fitter is not None:
            with Dataset(data["nominal"]) as ds:
                errors = _parameter_errors(out / NOMINAL / "seed0" / fitter, ds.model_xml)
        return errors, targets(cells, floors, errors, smoother)

    return _run(data, CONDITIONS, prior, out, protocol, judged, full=full, progress=progress, mapper=mapper)


def run_data_ladder(data: Path, prior: Path, out: Path, protocol: Protocol, *,
                    progress: Callable[[str], None] | None = None, mapper: Mapper = local_map) -> LadderRecord:
    """The ladder on one dataset of observations, such as an imported log (``DATA_CONDITIONS``): every rung from
    its noisy q, judged as the evaluation judges that file (against the observed q where it holds no truth),
    and whether the residual beats its prior there; the targets made for the nominal finger and its plant
    need their datasets and do not apply."""
    def judged(cells, floors, smoother, fitter, out):
        return {}, [_residual_vs_fit(cells, cond, split) for split in JUDGED_SPLITS for cond in DATA_CONDITIONS
                    if cond.window_starts is None]

    with Dataset(Path(data)) as ds:
        reference = OBSERVED if ds.observation_only else TRUTH
    return _run({"data": Path(data)}, DATA_CONDITIONS, prior, out, protocol, judged, full=None, progress=progress,
                mapper=mapper, reference=reference)


def _run(data: Mapping[str, Path], conditions: Sequence[Condition], prior: Path, out: Path, protocol: Protocol,
         judged: Callable[..., tuple[dict[str, float], list[Target]]], *, full: Path | None,
         progress: Callable[[str], None] | None, mapper: Mapper, reference: str = TRUTH) -> LadderRecord:
    say = progress or (lambda _: None)
    t0 = time.perf_counter()
    protocol = dataclasses.replace(protocol, learners=tuple(k for k in LADDER_KINDS if k in protocol.learners),
                                   prior=str(prior))
    results, seconds = {}, {}
    # Runs of its own already there: an interrupted ladder resumed (the benchmark's folder it reuses is not its own).
    resumed = Path(out).is_dir() and next(Path(out).rglob(RUN_JSON), None) is not None
    for k, cond in enumerate(conditions):
        start = time.perf_counter()
        column = f"column {k + 1}/{len(conditions)} "
        shared = None if full is None else Path(full) / data[cond.dataset].stem
        free = free_column(cond, conditions)
        settings = None if free is None else {name: m.setting for r in results[free.name]
                                             for name, m in r.models.items()}
        results[cond.name] = run_condition(cond, data[cond.dataset], out / cond.name, protocol, full=shared,
                                           progress=lambda text, c=column: say(c + text), mapper=mapper,
                                           settings=settings)
        seconds[cond.name] = time.perf_counter() - start
    fitter = next((k for k in protocol.learners if REGISTRY[k].fits_prior), None)
    fits: dict[str, Fitted] = {}
    if fitter is not None:
        for name, records in results.items():
            model = next((r.models[fitter] for r in records if fitter in r.models), None)
            if model is not None:  # not in the ablation's columns
                fits[name] = Fitted(stopped=model.stopped[0], seconds=model.seconds[0])
    cells = table(results)
    floors = {name: {split: _floor(r, split) for split in JUDGED_SPLITS} for name, r in results.items()}
    smoother = {name: {split: _floor(r, split, FROM_SMOOTHER) for split in JUDGED_SPLITS}
                for name, r in results.items()}
    errors, verdicts = judged(cells, floors, smoother, fitter, out)
    record = LadderRecord(
        schema_version=LADDER_SCHEMA, created_utc=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        conditions=tuple(conditions), datasets={k: str(v) for k, v in data.items()}, prior=str(prior), rungs=RUNGS,
        protocol=BenchmarkProtocol(**protocol.to_dict()),
        sysid=dict(dict(protocol.overrides).get(fitter, ())) if fitter else {}, horizon=HORIZON, cells=cells,
        floors=floors, sysid_parameter_errors_pct=errors, sysid_fits=fits,
        seconds=Seconds(conditions=seconds, total=time.perf_counter() - t0, resumed=resumed),
        targets=tuple(verdicts), smoother_floors=smoother, reference=reference, machine=Machine.here())
    out.mkdir(parents=True, exist_ok=True)
    record.write(out / LADDER_JSON)
    return record


def _number(cell: Cell | None) -> str:
    """A cell's median [range] and ratio; a seed that diverged is the range's end it sets (a median over seeds
    most of which diverged is itself diverged)."""
    if cell is None or cell.median is None:
        return "diverged" if cell is not None else "-"
    end = lambda x: "diverged" if x is None else f"{x:.2g}"  # noqa: E731
    return f"{cell.median:.3g} [{end(cell.min)}, {end(cell.max)}]" + (f" {cell.ratio:.2g}x" if cell.ratio is not None
                                                                         else "")


def ladder_block(record: LadderRecord, split: str = "test") -> str:
    """The README's table for one split: a row per learner by rung, a column per condition but the ablation's
    (``ablation_block``)."""
    conditions = [c for c in record.conditions if not c.ablation]
    lines = ["| given | learner | " + " | ".join(c.label for c in conditions) + " |",
             "|---|---|" + "---|" * len(conditions)]
    for rung in record.rungs:
        for k, kind in enumerate(rung.learners):
            cells = [_number(record.cell(c.name, split, kind)) for c in conditions]
            lines.append(f"| {rung.given if k == 0 else ''} | {kind} | " + " | ".join(cells) + " |")
    rows = [("MuJoCo from the start estimated over the prefix", record.floors),
            ("MuJoCo from the smoother's estimate", record.smoother_floors)]
    if record.smoother_floors is None:  # a record whose models all started from the smoother: its one floor
        rows = [("MuJoCo from the smoother's estimate", record.floors)]
    for label, floors in rows:
        lines.append(f"| {label} | floor | " + " | ".join(
            "-" if (f := floors[c.name][split]) is None else f"{f:.3g}" for c in conditions) + " |")
    lines.append("")
    against = record.reference or TRUTH
    where = record.machine.describe() if record.machine else "this machine's cores"
    lines.append(f"{split}, {record.horizon.removesuffix('s')} s q RMSE (rad) against {against}: median "
                 f"[range] over {record.protocol.seeds} seeds, and the ratio to the best plain learner's "
                 f"median in the same column. `make ladder` took {record.seconds.total / 60:.0f} min on {where}"
                 + (" (resumed: the time of its last command, without the runs it found finished)."
                    if record.seconds.resumed else "."))
    return "\n".join(lines) + "\n"


def ablation_block(record: LadderRecord) -> str:
    """What the free window starts buy each learner: per ablated column and split, its cell from free starts, from
    the smoother's, and their ratio (below 1: the free starts are better)."""
    pairs = [(free_column(c, record.conditions), c) for c in record.conditions if c.ablation]
    if not pairs:
        return "This record holds no ablation of the window starts.\n"
    heads = [f"{free.label.removeprefix('noisy q only, ')}, {split}" for free, _ in pairs for split in JUDGED_SPLITS]
    lines = ["| learner | " + " | ".join(heads) + " |", "|---|" + "---|" * len(heads)]
    for kind in LADDER_KINDS:
        cells = []
        for free, smoothed in pairs:
            for split in JUDGED_SPLITS:
                a, b = record.cell(free.name, split, kind), record.cell(smoothed.name, split, kind)
                if a is None or b is None:
                    cells.append(None)
                    continue
                ratio = "" if a.median is None or not b.median else f" ({a.median / b.median:.2g}x)"
                cells.append(f"{_median(a)} / {_median(b)}{ratio}")
        if any(cells):
            lines.append(f"| {kind} | " + " | ".join(c or "-" for c in cells) + " |")
    lines += ["", f"{record.horizon.removesuffix('s')} s q RMSE (rad), median over {record.protocol.seeds} seeds: "
                  "free window starts / the smoother's window starts (their ratio), each learner at the setting its "
                  "free column chose."]
    return "\n".join(lines) + "\n"


def _median(cell: Cell) -> str:
    return "diverged" if cell.median is None else f"{cell.median:.3g}"


def targets_block(record: LadderRecord) -> str:
    """One line per ladder target: its verdict and number."""
    lines = []
    for t in record.targets:
        value = t.reason if t.reason else "not finite" if t.value is None else f"{t.value:.3g}"
        lines.append(f"- {t.name} ({t.split}): **{t.status}**, {value} (target <= {t.threshold:g}): "
                     f"{t.details['what']}")
    return "\n".join(lines) + "\n"


def conclusion_block(record: LadderRecord, split: str = "test") -> str:
    """The numbers behind which rung to use when: per condition, the best learner of every rung, the best one
    not given the MJCF, and MuJoCo's own floor from the estimated state."""
    lines = []
    without_mjcf = [k for rung in record.rungs[:-1] for k in rung.learners]  # the last rung is given the MJCF
    for c in (c for c in record.conditions if not c.ablation):  # the ablation's: ablation_block
        cells = {k: v for k, v in record.cells[c.name][split].items() if v is not None and v.median is not None}
        if not cells:
            continue
        best = min(cells, key=lambda k: cells[k].median)
        parts = [f"best of every rung {best}, {_measured(cells[best])}"]
        others = [k for k in without_mjcf if k in cells]
        if others and best not in others:
            alone = min(others, key=lambda k: cells[k].median)
            parts.append(f"best not given the MJCF {alone}, {_measured(cells[alone])}")
        floor = record.floors[c.name][split]
        if floor:
            parts.append(f"MuJoCo from the estimated state {floor:.3g} rad "
                         f"({best} {cells[best].median / floor:.2g}x it)")
        lines.append(f"- {c.label}: " + "; ".join(parts) + ".")
    against = record.reference or TRUTH
    lines += ["", f"{split}, {record.horizon.removesuffix('s')} s q RMSE against {against}, median over "
                  f"{record.protocol.seeds} seeds, and its ratio to the best plain learner's in the same condition."]
    return "\n".join(lines) + "\n"


def _measured(cell: Cell) -> str:
    ratio = "" if cell.ratio is None else f", {cell.ratio:.2g}x the best plain learner"
    return f"{cell.median:.3g} rad{ratio}"
