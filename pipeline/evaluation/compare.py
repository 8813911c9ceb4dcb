"""One split of a runs folder compared with MuJoCo: every model's and floor's rollout from the same starts,
MuJoCo's energy and power at the predicted states, and every metric over every horizon, as the split's
record (``records.results.SplitResults``)."""

from __future__ import annotations

import collections
import dataclasses
import functools
import time
from collections.abc import Mapping, Sequence

import numpy as np

from pipeline.evaluation.cache import FLOORS, RolloutCache, rollout_key, run_source
from pipeline.evaluation.metrics import (
    exchange_power,
    finite,
    finite_series,
    make_horizons,
    normalised_rms,
    normalised_rmse,
    per_trajectory_errors,
    power_balance,
    prefix_rmse,
    quantile,
    relative_energy_error,
    summarize,
)
from pipeline.records.results import (
    EnergySeries,
    Growth,
    Horizon,
    HorizonMetrics,
    OneStep,
    Source,
    SplitResults,
    Summary,
    Truth,
    TruthHorizon,
)
from pipeline.runs.folder import RunsFolder
from pipeline.runs.kind import Prediction
from pipeline.sim.mechanics import Motion

GROWTH_POINTS = 40  # log-spaced prefix lengths of the error-growth curves in results.json


@dataclasses.dataclass(frozen=True)
class SplitInputs:
    """One split's selected trajectories as read, with its horizons."""

    split: str
    indices: np.ndarray
    arrays: dict[str, np.ndarray]  # the runs' coordinates and rates, ctrl, q, qdot, energies: (N, T[, dim])
    horizons: list[Horizon]

    @property
    def steps(self) -> int:
        """Records of the longest horizon: shorter horizons are prefixes of its rollout."""
        return max(h.steps for h in self.horizons)


def split_inputs(folder: RunsFolder, split: str, indices: np.ndarray, horizons_s: Sequence[float],
                 extra_horizons: Sequence[float]) -> SplitInputs:
    """The split's selected trajectories: every array the comparison in (q, p) and the models' own states
    and rates need, with the horizons clipped to them."""
    a = folder.read(split, indices)
    horizons = make_horizons(horizons_s, a["q"].shape[1], folder.dt, extra=extra_horizons)
    return SplitInputs(split=split, indices=indices, arrays=a, horizons=horizons)


@dataclasses.dataclass(frozen=True)
class Rolled:
    """One split's rollouts: every model's and every MuJoCo floor's, over its longest horizon."""

    predictions: dict[str, Prediction]
    floors: dict[str, tuple[np.ndarray, np.ndarray]]  # floor name -> (q, p), each (N, steps + 1, n)
    floor_seconds: float


def roll_out(folder: RunsFolder, inputs: Sequence[SplitInputs], cache: RolloutCache | None = None,
             sources: Sequence[str] | None = None) -> dict[str, Rolled]:
    """Every model and floor from each selected trajectory's start: {split: Rolled}.

    The splits that share a horizon go through one batched rollout per model and one for the floors. With a
    ``cache``, each source's rollouts are read from it where kept and kept once made. ``sources``: only these
    (run names, and ``cache.FLOORS`` for MuJoCo's floors); default every model and the floors.
    """
    wanted = [*folder.models, FLOORS] if sources is None else list(sources)
    runs = {run.name: run for run in folder.runs}
    out = {}
    for steps in sorted({inp.steps for inp in inputs}):
        selection = {inp.split: inp.indices for inp in inputs if inp.steps == steps}
        predicted: dict[str, dict[str, Prediction]] = {split: {} for split in selection}
        for name in (n for n in folder.models if n in wanted):
            key = None if cache is None else rollout_key(folder, run_source(runs[name]), selection, steps)
            kept = None if key is None else cache.predictions(key)
            if kept is None:
                kept = {split: by_name[name] for split, by_name in folder.rollouts(selection, steps, [name]).items()}
                if key is not None:
                    cache.keep_predictions(key, kept)
            for split in selection:
                predicted[split][name] = kept[split]
        floors: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {split: {} for split in selection}
        seconds = 0.0
        if FLOORS in wanted:
            key = None if cache is None else rollout_key(folder, FLOORS, selection, steps)
            kept_floors = None if key is None else cache.floors(key)
            if kept_floors is None:
                t0 = time.perf_counter()
                rolled = folder.floor_rollouts(selection, steps)
                kept_floors = rolled, time.perf_counter() - t0
                if key is not None:
                    cache.keep_floors(key, *kept_floors)
            floors |= kept_floors[0]
            seconds = kept_floors[1]
        share = seconds / sum(len(i) for i in selection.values())
        for split, indices in selection.items():
            out[split] = Rolled(predictions=predicted[split], floors=floors[split], floor_seconds=share * len(indices))
    return out


@dataclasses.dataclass(frozen=True)
class SplitMotion:
    """One split's truth and every source's motion (states, energies, port powers), over its longest horizon."""

    inputs: SplitInputs
    truth: Motion
    sources: dict[str, Motion]  # the models, then the floors
    floors: tuple[str, ...]  # which of the sources are MuJoCo floors
    energy: dict[str, np.ndarray]  # own H along each model's rollout, where it has one
    joints: tuple[str, ...]  # the coordinates' names
    dt: float  # record interval (s)

    @functools.cached_property
    def power_scale(self) -> np.ndarray:
        """(N, T - 2) the truth's exchange power, the power residual's normaliser."""
        return exchange_power(self.truth.kinetic, self.truth.potential, self.dt)

    @functools.cached_property
    def energy_error(self) -> dict[str, np.ndarray]:
        """(N, T) each source's ``relative_energy_error`` against the truth."""
        return {name: relative_energy_error(m.total, self.truth.total) for name, m in self.sources.items()}

    def drift(self, name: str) -> np.ndarray | None:
        """(N, T) the relative change of a model's own H along its rollout, if it has one."""
        own = self.energy.get(name)
        return None if own is None else relative_energy_error(own, np.broadcast_to(own[:, :1], own.shape))

    @classmethod
    def of(cls, folder: RunsFolder, inp: SplitInputs, rolled: Rolled) -> SplitMotion:
        window = slice(0, inp.steps + 1)
        a, (qk, pk) = inp.arrays, folder.coordinates.keys()[:2]
        ctrl = a["ctrl"][:, window]
        motion = folder.mechanics.motion
        sources = {name: motion(pr.q, pr.p, ctrl) for name, pr in rolled.predictions.items()}
        sources |= {name: motion(q, p, ctrl) for name, (q, p) in rolled.floors.items()}
        return cls(inputs=inp, truth=motion(a[qk][:, window], a[pk][:, window], ctrl), sources=sources,
                   floors=tuple(rolled.floors),
                   energy={n: pr.energy for n, pr in rolled.predictions.items() if pr.energy is not None},
                   joints=folder.coordinates.joints, dt=folder.dt)


def power_summary(motion: Motion, scale: np.ndarray, steps: int, dt: float) -> Summary | None:
    """Power-balance residual over instants 1 .. steps - 1, over ``scale`` (the truth's exchange power,
    ``metrics.exchange_power``); None below 2 steps."""
    if steps < 2:  # a central difference needs instants on both sides
        return None
    window = slice(0, steps + 1)
    residual, _ = power_balance(motion.total[:, window], motion.power_in[:, window], motion.power_out[:, window], dt)
    return summarize(normalised_rms(residual, scale[:, : steps - 1]))


def horizon_metrics(split: SplitMotion, name: str, h: Horizon) -> HorizonMetrics:
    """Every error metric of one source of a split over one horizon (records 1..h.steps), summarised over
    trajectories."""
    s, motion, truth = h.steps, split.sources[name], split.truth
    errors: dict[str, Summary | dict[str, Summary]] = {}
    for part, pred, true in (("q", motion.q, truth.q), ("p", motion.p, truth.p)):
        errs = per_trajectory_errors(pred[:, 1 : s + 1], true[:, 1 : s + 1])
        for stat in ("rmse", "mae"):
            errors[f"{part}_{stat}"] = summarize(errs[stat])
            errors[f"{part}_{stat}_joints"] = {j: summarize(errs[f"{stat}_joints"][:, k])
                                               for k, j in enumerate(split.joints)}
    drift = split.drift(name)
    return HorizonMetrics(**errors, energy_error=summarize(split.energy_error[name][:, s]),
                          power_residual=power_summary(motion, split.power_scale, s, split.dt),
                          learned_energy_drift=None if drift is None else summarize(drift[:, s]))


def one_step_errors(folder: RunsFolder, a: Mapping[str, np.ndarray]) -> dict[str, OneStep]:
    """Eq. 11's terms (the normalised RMSE of the predicted q' and s') on every recorded sample of the
    selected trajectories, for the models with a field, each in its own state (q, p) or (q, q')."""
    flat = lambda v: v.reshape(-1, v.shape[-1])  # noqa: E731
    out = {}
    if folder.observed:  # learned on q alone, a model's own momentum and rates are not the recorded ones
        return out
    for name, model in folder.models.items():
        if not model.has_field:
            continue
        qk, sk, qdk, sdk = folder.coordinates.keys(model.state)
        x = flat(np.concatenate([a[qk], a[sk]], axis=-1))
        xdot = flat(np.concatenate([a[qdk], a[sdk]], axis=-1))
        pred = model.field(x, flat(a["ctrl"]))
        n = x.shape[1] // 2  # the field's error over the recorded rates' spread
        out[name] = OneStep(qdot=finite(normalised_rmse(pred[:, :n], xdot[:, :n])),
                            pdot=finite(normalised_rmse(pred[:, n:], xdot[:, n:])))
    return out


def growth_indices(steps: int) -> np.ndarray:
    return np.unique(np.round(np.geomspace(1, steps, min(GROWTH_POINTS, steps))).astype(int))


@dataclasses.dataclass(frozen=True)
class Compared:
    """One split compared: its record, and the motion and curves its figures draw from."""

    record: SplitResults
    motion: SplitMotion
    growth: dict[str, dict[str, np.ndarray]]  # source -> {q, p}: the median RMSE over records 1..k, each k
    energy_quantiles: dict[str, np.ndarray]  # source -> (3, T): quartiles of the relative energy error


def compare_split(folder: RunsFolder, inp: SplitInputs, rolled: Rolled) -> Compared:
    """Every metric of one split, from its models' and floors' rollouts (``roll_out``)."""
    dt, a, indices, horizons, steps = folder.dt, inp.arrays, inp.indices, inp.horizons, inp.steps
    kinds = folder.excitation_kinds(inp.split)
    motion = SplitMotion.of(folder, inp, rolled)
    truth, window, records = motion.truth, slice(0, steps + 1), a["q"].shape[1]
    recorded = a["energy_kinetic"][:, window] + a["energy_potential"][:, window]
    one_step = one_step_errors(folder, a)
    sources = {name: Source(horizons={h.label: horizon_metrics(motion, name, h) for h in horizons},
                            one_step=one_step.get(name)) for name in motion.sources}
    grid = growth_indices(steps)
    growth = {name: {"q": quantile(prefix_rmse(m.q, truth.q), 0.5, axis=0),
                     "p": quantile(prefix_rmse(m.p, truth.p), 0.5, axis=0)} for name, m in motion.sources.items()}
    energy_quantiles = {name: quantile(e, [0.25, 0.5, 0.75], axis=0) for name, e in motion.energy_error.items()}
    seconds = tuple(float(x) for x in (grid * dt).tolist())
    record = SplitResults(
        trajectories=len(indices), indices=tuple(int(i) for i in indices),
        excitation=dict(collections.Counter(kinds[i] for i in indices)), records=records,
        duration_s=(records - 1) * dt, horizons=tuple(horizons),
        # MuJoCo's energy of the truth mapped through the same (q, p) -> (qpos, qvel) as the models,
        # against the energy recorded at the simulated state: checks the mapping.
        energy_mapping_mismatch=finite(np.max(relative_energy_error(truth.total, recorded))),
        truth=Truth(horizons={h.label: TruthHorizon(power_residual=power_summary(truth, motion.power_scale, h.steps,
                                                                                 dt)) for h in horizons}),
        models={n: s for n, s in sources.items() if n not in motion.floors},
        floors={n: s for n, s in sources.items() if n in motion.floors},
        growth=Growth(seconds=seconds, q_rmse={k: finite_series(v["q"][grid - 1]) for k, v in growth.items()},
                      p_rmse={k: finite_series(v["p"][grid - 1]) for k, v in growth.items()}),
        energy_error_series=EnergySeries(seconds=seconds, median={k: finite_series(v[1][grid])
                                                                  for k, v in energy_quantiles.items()}))
    return Compared(record=record, motion=motion, growth=growth, energy_quantiles=energy_quantiles)
