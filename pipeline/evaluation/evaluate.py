"""Evaluation of every trained run in a runs folder against the MuJoCo ground truth.

``evaluate_runs`` is the one entry point: it finds the runs and their dataset (``pipeline.training.runs``),
rolls every model and two MuJoCo floors out from each held-out trajectory's initial state under
its recorded controls, computes every metric (``pipeline.evaluation.metrics``) with MuJoCo's energy and
power at the predicted states (``pipeline.sim.mechanics``), judges the targets (``pipeline.evaluation.targets``)
and writes ``results.json`` (documented in docs/results.md), ``results.md`` (``pipeline.evaluation.report``)
and ``figures/*.png`` into the runs folder.

Conventions of ``results.json``: times in s, angles in rad, momenta in N m s (hinges); a summary
is ``{median, mean, q25, q75, iqr, diverged, n}`` over trajectories; ``null`` stands for a
non-finite number (a diverged rollout counts as infinitely wrong), and a missing key means the
metric does not apply.
"""

from __future__ import annotations

import collections
import dataclasses
import datetime
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from pipeline import learners
from pipeline.data.dataset import Dataset, state_keys
from pipeline.evaluation import figures
from pipeline.evaluation.identification import parameter_comparison
from pipeline.evaluation.metrics import (
    ENERGY_FLOOR,
    Horizon,
    exchange_power,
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
from pipeline.evaluation.report import FIGURES_DIR, RESULTS_JSON, RESULTS_MD, results_markdown
from pipeline.evaluation.results import EVALUATION_SCHEMA, EvaluationResults
from pipeline.evaluation.targets import PAPER_TARGET_RATIO, REFERENCE_HORIZON_S, TARGET_RATIO, target_horizons, targets
from pipeline.files import atomic_write_text
from pipeline.sim import constraints
from pipeline.sim.excitation import KINDS as EXCITATION_KINDS
from pipeline.sim.mechanics import Mechanics, Motion
from pipeline.sim.models import from_xml
from pipeline.sim.plan import SPLITS
from pipeline.sim.simulate import coordinates, initial_states, rollout_records
from pipeline.training.checkpoint import check_compatible, load_learner
from pipeline.training.predictions import learned_energy, predict, vector_field
from pipeline.training.runs import Run, common_dataset, discover_runs

PERTURBATION = 1e-6  # rad and rad/s added to each independent coordinate for the sensitivity floor
GROWTH_POINTS = 40  # log-spaced prefix lengths of the error-growth curves in results.json
FIGURE_POINTS = 4000  # instants drawn per series in the figures (results.json keeps every one)


# ----------------------------------------------------------------------------- MuJoCo floors


def alternative_integrator(mj: mujoco.MjModel) -> mujoco.mjtIntegrator:
    """implicitfast for a model that uses RK4 (this project's), RK4 otherwise."""
    rk4 = mujoco.mjtIntegrator.mjINT_RK4
    return mujoco.mjtIntegrator.mjINT_IMPLICITFAST if int(mj.opt.integrator) == int(rk4) else rk4


def perturb(mj: mujoco.MjModel, qpos: np.ndarray, qvel: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray]:
    """Adds ``eps`` (rad, rad/s) to every independent joint, then sets dependent joints from the equalities."""
    red = constraints.reduction(mj)
    qpos, qvel = qpos.copy(), qvel.copy()
    qpos[:, mj.jnt_qposadr[red.independent]] += eps
    qvel[:, mj.jnt_dofadr[red.independent]] += eps
    return constraints.project(mj, red, qpos, qvel)


def mujoco_floor(xml: str, qpos0: np.ndarray, qvel0: np.ndarray, ctrl: np.ndarray, record_every: int,
                 keys: tuple[str, str], *, integrator: mujoco.mjtIntegrator | None = None, perturbation: float = 0.0,
                 threads: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(q, p), each (N, T, n) in the run coordinates ``keys``, of MuJoCo itself from the same
    initial states and controls, optionally with another integrator or a perturbed initial state.

    Every trajectory starts cold (``rollout_records``' zero warm start), as the dataset's did, so
    the result does not depend on the thread count.

    Args:
        xml: the dataset's MJCF.
        qpos0, qvel0: (N, nq), (N, nv) the recorded initial states.
        ctrl: (N, T, nu) the recorded controls.
        record_every: simulation steps per record.
        keys: the dataset arrays of q and p (``q_ind``, ``p_ind`` or ``q``, ``p``).
        integrator: ``None`` keeps the model's.
        perturbation: added to each independent coordinate's qpos (rad) and qvel (rad/s).
        threads: rollout threads (0: one per core).
    """
    mj = from_xml(xml, integrator=integrator)
    if perturbation:
        qpos0, qvel0 = perturb(mj, qpos0, qvel0, perturbation)
    states = rollout_records(mj, initial_states(mj, qpos0, qvel0), ctrl, record_every, threads=threads)
    arrays = coordinates(mj, states, constraints.reduction(mj))
    return arrays[keys[0]], arrays[keys[1]]


def floor_rollouts(xml: str, qpos0: np.ndarray, qvel0: np.ndarray, ctrl: np.ndarray, record_every: int,
                   keys: tuple[str, str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The two floors by name: MuJoCo (a) with another integrator, (b) from an initial state
    perturbed by ``PERTURBATION``: the error the system's own sensitivity allows."""
    alt = alternative_integrator(from_xml(xml))
    args = (xml, qpos0, qvel0, ctrl, record_every, keys)
    return {f"mujoco_{alt.name.removeprefix('mjINT_').lower()}": mujoco_floor(*args, integrator=alt),
            f"mujoco_perturbed_{PERTURBATION:g}": mujoco_floor(*args, perturbation=PERTURBATION)}


# ----------------------------------------------------------------------------- selection


def select_trajectories(kinds: Sequence[str], excitation: Sequence[str] | None, max_trajectories: int | None,
                        split: str) -> np.ndarray:
    """Indices of the trajectories whose excitation kind is in ``excitation`` (all if None), the first ``max``.

    Raises:
        ValueError: no trajectory of those kinds.
    """
    idx = [i for i, k in enumerate(kinds) if excitation is None or k in excitation]
    if not idx:
        have = dict(collections.Counter(kinds))
        raise ValueError(f"split {split!r} has no trajectories of excitation {list(excitation or [])}: it has {have}")
    return np.array(idx[:max_trajectories] if max_trajectories else idx, dtype=int)


def _check_arguments(horizons_s, splits, excitation, max_trajectories) -> None:
    if not horizons_s or any(not (isinstance(h, int | float) and math.isfinite(h) and h > 0) for h in horizons_s):
        raise ValueError(f"horizons must be positive numbers of seconds, got {list(horizons_s)}")
    if not splits or any(s not in SPLITS for s in splits):
        raise ValueError(f"splits must be among {SPLITS}, got {list(splits)}")
    if excitation is not None:
        unknown = [k for k in excitation if k not in EXCITATION_KINDS]
        if not excitation or unknown:
            raise ValueError(f"unknown excitation kind(s) {unknown or list(excitation)}: "
                             f"expected some of {EXCITATION_KINDS}")
    if max_trajectories is not None and (not isinstance(max_trajectories, int) or max_trajectories < 1):
        raise ValueError(f"max_trajectories must be a positive integer, got {max_trajectories!r}")


# ----------------------------------------------------------------------------- per-split evaluation


def power_summary(motion: Motion, scale: np.ndarray, steps: int, dt: float) -> dict[str, float | int] | None:
    """Power-balance residual over instants 1 .. steps - 1, over ``scale`` (the truth's exchange power,
    ``metrics.exchange_power``); None below 2 steps."""
    if steps < 2:  # a central difference needs instants on both sides
        return None
    window = slice(0, steps + 1)
    residual, _ = power_balance(motion.total[:, window], motion.power_in[:, window], motion.power_out[:, window], dt)
    return summarize(normalised_rms(residual, scale[:, : steps - 1]))


def horizon_metrics(motion: Motion, truth: Motion, energy_error: np.ndarray, power_scale: np.ndarray, h: Horizon,
                    joints: Sequence[str], dt: float, learned_drift: np.ndarray | None = None) -> dict[str, Any]:
    """Every error metric of one source over one horizon (records 1..h.steps), summarised over trajectories.

    Args:
        motion, truth: the source's and the truth's states and energies, (N, T[, n]).
        energy_error: (N, T) ``relative_energy_error`` of the source.
        power_scale: (N, T - 2) the truth's exchange power, the power residual's normaliser.
        learned_drift: (N, T) the relative change of the model's own H along its rollout, if it has one.
        h: the horizon; joints: coordinate names; dt: record interval (s).
    """
    s = h.steps
    out: dict[str, Any] = {}
    for name, pred, true in (("q", motion.q, truth.q), ("p", motion.p, truth.p)):
        errs = per_trajectory_errors(pred[:, 1 : s + 1], true[:, 1 : s + 1])
        for stat in ("rmse", "mae"):
            out[f"{name}_{stat}"] = summarize(errs[stat])
            out[f"{name}_{stat}_joints"] = {j: summarize(errs[f"{stat}_joints"][:, k]) for k, j in enumerate(joints)}
    out["energy_error"] = summarize(energy_error[:, s])
    power = power_summary(motion, power_scale, s, dt)
    if power is not None:
        out["power_residual"] = power
    if learned_drift is not None:
        out["learned_energy_drift"] = summarize(learned_drift[:, s])
    return out


def _growth_indices(steps: int) -> np.ndarray:
    return np.unique(np.round(np.geomspace(1, steps, min(GROWTH_POINTS, steps))).astype(int))


@dataclasses.dataclass
class SplitResult:
    """One split's summary (for results.json) and the arrays its figures need."""

    record: dict[str, Any]
    figure_data: dict[str, Any]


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


def _split_inputs(ds: Dataset, split: str, indices: np.ndarray, keys: Sequence[str], horizons_s: Sequence[float],
                  extra_horizons: Sequence[float]) -> SplitInputs:
    """``keys``: every array the models' states and rates and the comparison's (q, p) need."""
    names = list(dict.fromkeys([*keys, "ctrl", "q", "qdot", "energy_kinetic", "energy_potential"]))
    a = ds.read(split, names, trajectories=indices)
    horizons = make_horizons(horizons_s, a[keys[0]].shape[1], ds.dt, extra=extra_horizons)
    return SplitInputs(split=split, indices=indices, arrays=a, horizons=horizons)


Rollouts = dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]  # split -> source -> (q, p), each (N, steps + 1, n)


def rollouts(ds: Dataset, inputs: Sequence[SplitInputs], keys: Sequence[str], models: Mapping[str, learners.Learner],
             mechanics: Mechanics) -> tuple[Rollouts, Rollouts, dict[str, dict[str, np.ndarray]], dict[str, float]]:
    """Every model and both MuJoCo floors rolled out from each trajectory's initial state, in (q, p).

    The splits that share a horizon go through one batched rollout per model (the per-step cost of
    a learned rollout is Python's, whatever the batch), then are split back. A model whose state is
    (q, q') starts from the recorded velocities and its predictions are mapped to momenta by
    MuJoCo's M(q) (``Mechanics.momenta``), so that every model is compared in ``keys``.

    Returns:
        (models, floors, energies, seconds): {split: {name: (q, p)}} for the models and the floors,
        {split: {name: (N, steps + 1) the model's own H along its rollout}} for the models that
        have one, and the wall time of each.
    """
    qk, pk = keys[:2]
    learned: Rollouts = {inp.split: {} for inp in inputs}
    energies: dict[str, dict[str, np.ndarray]] = {inp.split: {} for inp in inputs}
    floors: Rollouts = {inp.split: {} for inp in inputs}
    seconds: dict[str, float] = collections.defaultdict(float)
    for steps in sorted({inp.steps for inp in inputs}):
        group = [inp for inp in inputs if inp.steps == steps]
        cat = {key: np.concatenate([inp.arrays[key][:, : steps + 1] for inp in group]) for key in group[0].arrays}
        ctrl = cat["ctrl"]
        bounds = np.cumsum([0] + [len(inp.indices) for inp in group])
        for name, model in models.items():
            sk = state_keys(qk, model.state)[1]
            x0 = np.concatenate([cat[qk][:, 0], cat[sk][:, 0]], axis=-1)
            t0 = time.perf_counter()
            pred = predict(model, x0, ctrl[:, :steps], ds.dt)
            seconds[name] += time.perf_counter() - t0
            n = pred.shape[-1] // 2
            own = learned_energy(model, pred) if model.has_hamiltonian else None
            if model.state == "velocity":
                flat = pred.reshape(-1, 2 * n)
                finite = np.isfinite(flat).all(-1)
                momenta = np.full((len(flat), n), np.nan)
                momenta[finite] = mechanics.momenta(flat[finite, :n], flat[finite, n:])
                pred = np.concatenate([pred[..., :n], momenta.reshape(*pred.shape[:-1], n)], axis=-1)
            for k, inp in enumerate(group):
                piece = pred[bounds[k] : bounds[k + 1]]
                learned[inp.split][name] = (piece[..., :n], piece[..., n:])
                if own is not None:
                    energies[inp.split][name] = own[bounds[k] : bounds[k + 1]]
        t0 = time.perf_counter()
        qpos0, qvel0 = cat["q"][:, 0], cat["qdot"][:, 0]
        for name, (q, p) in floor_rollouts(ds.model_xml, qpos0, qvel0, ctrl, int(ds.attrs["record_every"]),
                                           (qk, pk)).items():
            for k, inp in enumerate(group):
                floors[inp.split][name] = (q[bounds[k] : bounds[k + 1]], p[bounds[k] : bounds[k + 1]])
        seconds["floors"] += time.perf_counter() - t0
    return learned, floors, energies, dict(seconds)


def _one_step_errors(a: Mapping[str, np.ndarray], keys: tuple[str, ...],
                     models: Mapping[str, learners.Learner]) -> dict[str, dict[str, float]]:
    """Eq. 11's terms (the normalised RMSE of the predicted q' and s') on every recorded sample of the
    selected trajectories, for models with a field, each in its own state (q, p) or (q, q')."""
    flat = lambda v: v.reshape(-1, v.shape[-1])  # noqa: E731
    out = {}
    for name, model in models.items():
        if not model.has_vector_field:
            continue
        qk, sk, qdk, sdk = state_keys(keys[0], model.state)
        x = flat(np.concatenate([a[qk], a[sk]], axis=-1))
        xdot = flat(np.concatenate([a[qdk], a[sdk]], axis=-1))
        pred = vector_field(model, x, flat(a["ctrl"]))
        n = x.shape[1] // 2  # eq. 11's terms: the field's error over the recorded rates' spread
        out[name] = {"qdot": normalised_rmse(pred[:, :n], xdot[:, :n]),
                     "pdot": normalised_rmse(pred[:, n:], xdot[:, n:])}
    return out


def _reference(horizons: Sequence[Horizon]) -> Horizon:
    return next((h for h in horizons if h.requested_s == REFERENCE_HORIZON_S), horizons[-1])


def _figure_data(record: Mapping, indices: np.ndarray, truth: Motion, sources: Mapping[str, Motion],
                 floors: Sequence[str], growth: Mapping, energy_quantiles: Mapping, horizons: Sequence[Horizon],
                 joints: Sequence[str], dt: float) -> dict[str, Any]:
    """The arrays the split's figures draw, from the first selected trajectory and the summaries."""
    traj = 0
    # Drawn series keep at most FIGURE_POINTS instants (always the first and last): a 400 s
    # trajectory's 40,001 records are ~10 per pixel column, and cost the figures 10x the time.
    T = truth.q.shape[1]
    shown = np.unique(np.linspace(0, T - 1, min(T, FIGURE_POINTS)).round().astype(int))
    state = lambda m: {"q": m.q[traj, shown], "p": m.p[traj, shown], "kinetic": m.kinetic[traj, shown],  # noqa: E731
                       "potential": m.potential[traj, shown], "total": m.total[traj, shown]}
    ref = _reference(horizons)
    boxes = {}
    for name, entry in [*record["models"].items(), *record["floors"].items()]:
        metrics = entry["horizons"][ref.label]
        boxes[name] = {stat: np.array([metrics[f"{stat}_joints"][j]["median"] for j in joints])
                       for stat in ("q_rmse", "q_mae", "p_rmse", "p_mae")}
    return {
        "time": shown * dt, "trajectory": int(indices[traj]),
        "joint": int(np.argmax(np.std(truth.q[traj], axis=0))),  # the joint that moves most in it
        "truth": state(truth), "predictions": {name: state(m) for name, m in sources.items()},
        "energy_error": {name: {"q25": q[0][shown], "median": q[1][shown], "q75": q[2][shown]}
                         for name, q in energy_quantiles.items()},
        "growth": {name: {k: v[shown[1:] - 1] for k, v in g.items()} for name, g in growth.items()},  # at time[1:]
        "boxes": boxes, "reference_horizon": ref, "floors": list(floors),
    }


def evaluate_split(ds: Dataset, inp: SplitInputs, keys: tuple[str, str, str, str],
                   models: Mapping[str, learners.Learner], learned: Mapping[str, tuple[np.ndarray, np.ndarray]],
                   floors: Mapping[str, tuple[np.ndarray, np.ndarray]], learned_energy: Mapping[str, np.ndarray],
                   joints: Sequence[str], mechanics: Mechanics) -> SplitResult:
    """Every metric of one split, from its models' and floors' rollouts (``rollouts``).

    Args:
        ds: the dataset; inp: the split's selected trajectories and horizons.
        keys: the runs' dataset arrays of (q, p, q', p').
        models: {run folder name: learner}; learned, floors: {name: (q, p)} rolled out over ``inp.steps``.
        learned_energy: {name: (N, inp.steps + 1)} the own H of the models that have one.
        joints: coordinate names; mechanics: MuJoCo energy and power in the runs' coordinates.
    """
    dt, a, indices, horizons, steps = ds.dt, inp.arrays, inp.indices, inp.horizons, inp.steps
    qk, pk = keys[:2]
    T = a[qk].shape[1]
    window = slice(0, steps + 1)
    ctrl = a["ctrl"][:, window]
    truth = mechanics.motion(a[qk][:, window], a[pk][:, window], ctrl)
    recorded = a["energy_kinetic"][:, window] + a["energy_potential"][:, window]
    power_scale = exchange_power(truth.kinetic, truth.potential, dt)
    sources = {name: mechanics.motion(q, p, ctrl) for name, (q, p) in learned.items()}
    floor_motion = {name: mechanics.motion(q, p, ctrl) for name, (q, p) in floors.items()}

    record: dict[str, Any] = {
        "trajectories": len(indices), "indices": indices.tolist(),
        "excitation": dict(collections.Counter(ds.excitation(inp.split)[i]["kind"] for i in indices)),
        "records": T, "duration_s": (T - 1) * dt, "horizons": [h.to_dict() for h in horizons],
        # MuJoCo's energy of the truth mapped through the same (q, p) -> (qpos, qvel) as the models,
        # against the energy recorded at the simulated state: checks the mapping.
        "energy_mapping_mismatch": float(np.max(relative_energy_error(truth.total, recorded))),
        "truth": {"horizons": {}}, "models": {}, "floors": {},
    }
    everything = {**sources, **floor_motion}
    energy_err = {name: relative_energy_error(m.total, truth.total) for name, m in everything.items()}
    for h in horizons:
        power = power_summary(truth, power_scale, h.steps, dt)
        record["truth"]["horizons"][h.label] = {} if power is None else {"power_residual": power}
    for name, motion in everything.items():
        drift = None if name not in learned_energy else relative_energy_error(
            learned_energy[name], np.broadcast_to(learned_energy[name][:, :1], learned_energy[name].shape))
        entry = {"horizons": {h.label: horizon_metrics(motion, truth, energy_err[name], power_scale, h, joints, dt,
                                                       drift) for h in horizons}}
        (record["models"] if name in sources else record["floors"])[name] = entry
    for name, errors in _one_step_errors(a, keys, models).items():
        record["models"][name]["one_step"] = errors

    grid = _growth_indices(steps)
    growth = {name: {"q": quantile(prefix_rmse(m.q, truth.q), 0.5, axis=0),
                     "p": quantile(prefix_rmse(m.p, truth.p), 0.5, axis=0)} for name, m in everything.items()}
    energy_quantiles = {name: quantile(e, [0.25, 0.5, 0.75], axis=0) for name, e in energy_err.items()}
    record["growth"] = {"seconds": (grid * dt).tolist(),
                        "q_rmse": {k: v["q"][grid - 1].tolist() for k, v in growth.items()},
                        "p_rmse": {k: v["p"][grid - 1].tolist() for k, v in growth.items()}}
    record["energy_error_series"] = {"seconds": (grid * dt).tolist(),
                                     "median": {k: v[1][grid].tolist() for k, v in energy_quantiles.items()}}
    figure_data = _figure_data(record, indices, truth, sources, list(floors), growth, energy_quantiles, horizons,
                               joints, dt)
    return SplitResult(record=record, figure_data=figure_data)


# ----------------------------------------------------------------------------- entry point


def _one_joint(state: Mapping[str, np.ndarray], j: int) -> dict[str, np.ndarray]:
    return {"q": state["q"][:, j], "p": state["p"][:, j], "energy": state["total"]}


def _write_figures(out_dir: Path, runs: Sequence[Run], split_results: Mapping[str, SplitResult],
                   identified: Mapping[str, Any], joints: Sequence[str]) -> list[str]:
    out_dir.mkdir(parents=True, exist_ok=True)
    written = [figures.loss_curves({r.name: r.record["history"] for r in runs}, out_dir / "loss_curves.png")]
    for split, res in split_results.items():
        d = res.figure_data
        j = d["joint"]
        tag = f"{split}, trajectory {d['trajectory']}"
        preds = d["predictions"]
        ref = d["reference_horizon"]
        written += [
            figures.trajectories(d["time"], d["truth"], preds, joints, out_dir / f"{split}_trajectory.png", title=tag),
            figures.phase_portraits(_one_joint(d["truth"], j), {n: _one_joint(s, j) for n, s in preds.items()},
                                    joints[j], out_dir / f"{split}_phase_portrait.png", title=tag),
            figures.phase_comparison(_one_joint(d["truth"], j), {n: _one_joint(s, j) for n, s in preds.items()},
                                     joints[j], out_dir / f"{split}_phase_comparison.png", title=tag),
            figures.energies(d["time"], d["truth"], preds, out_dir / f"{split}_energy.png", title=tag),
            figures.error_boxes(d["boxes"], joints, out_dir / f"{split}_error_boxes.png",
                                title=f"{split}, {ref.seconds:g} s horizon", floors=d["floors"]),
            figures.error_growth(d["time"][1:], d["growth"], out_dir / f"{split}_error_growth.png", title=split,
                                 floors=d["floors"]),
            figures.energy_error(d["time"], d["energy_error"], out_dir / f"{split}_energy_error.png", title=split,
                                 floors=d["floors"]),
        ]
    if identified:
        written.append(figures.identified_parameters({n: e["parameters"] for n, e in identified.items()},
                                                     out_dir / "identified_parameters.png"))
    return [f"{FIGURES_DIR}/{Path(p).name}" for p in written]


def evaluate_runs(runs_dir: Path, *, models: list[str] | None = None, horizons_s: Sequence[float] = (1.0, 5.0, 20.0),
                  splits: Sequence[str] = ("test", "test_ood"), excitation: tuple[str, ...] | None = None,
                  max_trajectories: int | None = None, device: str = "cpu") -> dict:
    """Evaluates every run of a runs folder on held-out trajectories and writes the report.

    Every model is rolled out from each selected trajectory's initial state under its recorded
    controls, once over the longest horizon (shorter horizons are prefixes of it), next to MuJoCo
    floors (another integrator; a 1e-6 perturbed initial state) from the same states.

    Args:
        runs_dir: folder whose subfolders are run folders (``checkpoint.pt`` and ``run.json``).
        models: only these run folders (by name); default all.
        horizons_s: prediction horizons (s); longer than the trajectories means clipped to them.
            The horizons the targets need (``targets.target_horizons``: 5 s, 10 s under the paper
            preset, the whole trajectory on conservative data) are added when missing.
        splits: dataset splits to evaluate, each separately.
        excitation: only trajectories of these excitation kinds (paper protocol: free, free_velocity).
        max_trajectories: at most this many trajectories per split (the first ones selected).
        device: torch device of the learners.

    Returns:
        The content of ``runs_dir/results.json`` (also written, with ``results.md`` and
        ``runs_dir/figures/*.png``): schema_version, runs_dir, created_utc, seconds, dataset,
        protocol, models, splits, identified, targets, notes, figures.

    Raises:
        ValueError: bad arguments, no runs, unknown model folders, runs of different datasets, or
            a dataset that cannot be found or has changed (one-line messages).
    """
    t_start = time.perf_counter()
    runs_dir = Path(runs_dir)
    horizons_s = tuple(horizons_s)
    _check_arguments(horizons_s, tuple(splits), excitation, max_trajectories)
    runs = discover_runs(runs_dir, models)
    data_path, provenance = common_dataset(runs, runs_dir)
    with Dataset(data_path) as ds:
        results = _evaluate(runs_dir, runs, ds, provenance, horizons_s, tuple(splits), excitation, max_trajectories,
                            device)
    # The targets are judged on the record, exactly what results.json holds, as results.md is written from it.
    record = EvaluationResults.from_dict(_json_ready({**results, "seconds": time.perf_counter() - t_start}))
    record = dataclasses.replace(record, targets=tuple(targets(record)))
    record.write(runs_dir / RESULTS_JSON)
    atomic_write_text(runs_dir / RESULTS_MD, results_markdown(record))
    return record.to_dict()


def _json_ready(value: Any) -> Any:
    """Plain JSON: numpy scalars and arrays to Python, non-finite floats to None."""
    if isinstance(value, Mapping):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple | np.ndarray):
        return [_json_ready(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _model_record(run: Run) -> dict[str, Any]:
    rec = run.record
    return {"kind": run.kind, "family": run.family, "preset": run.preset,
            "best_epoch": rec["best"]["epoch"], "best_val_rollout_rmse": rec["best"].get("val_rollout_rmse"),
            "stopped": rec["stopped"], "epochs": len(rec["history"]), "train_seconds": rec["seconds"],
            "paper_table": bool(run.train_config.get("paper_table"))}


def _protocol(runs: Sequence[Run], ds: Dataset) -> dict[str, Any]:
    """The protocol as recorded: the runs' training preset (run.json) and the dataset's own config."""
    paper = all(r.preset == "paper" for r in runs)
    return {"paper": paper, "paper_reason": "every run trained with --preset paper" if paper else "",
            "conservative": ds.conservative}


def _load_models(runs: Sequence[Run], ds: Dataset, keys: tuple[str, ...], device: str) -> dict[str, learners.Learner]:
    out = {}
    for run in runs:
        model, payload = load_learner(run.path, device=device)
        check_compatible(payload, ds, keys)
        out[run.name] = model.eval()
    return out


def _identified(runs: Sequence[Run], ds: Dataset, mj: mujoco.MjModel, reduced: bool) -> dict[str, Any]:
    constraint = ds.root("constraint_matrix") if reduced else None
    return {run.name: parameter_comparison(run.record["identified"], mj, list(ds.attrs["independent_joints"]),
                                           constraint)
            for run in runs if run.family == "physical" and "identified" in run.record}


def _dataset_record(ds: Dataset, provenance: Mapping, keys: Sequence[str], joints: Sequence[str]) -> dict[str, Any]:
    return {"path": str(ds.path), "sha256": provenance["sha256"], "model_name": provenance["model_name"],
            "coordinates": list(keys), "dt": ds.dt, "record_every": int(ds.attrs["record_every"]),
            "integrator": ds.attrs["integrator"], "joints": list(joints), "all_joints": list(ds.attrs["joint_names"]),
            "independent_joints": list(ds.attrs["independent_joints"])}


def _evaluate(runs_dir: Path, runs: Sequence[Run], ds: Dataset, provenance: Mapping, horizons_s: Sequence[float],
              splits: Sequence[str], excitation: Sequence[str] | None, max_trajectories: int | None,
              device: str) -> dict[str, Any]:
    """``evaluate_runs`` once its runs and dataset are found: the results, with the figures written."""
    missing = [s for s in splits if s not in ds.splits]
    if missing:
        raise ValueError(f"dataset {ds.path} has no split(s) {missing}: it has {list(ds.splits)}")
    mj = from_xml(ds.model_xml)
    if int(ds.attrs["record_every"]) != round(ds.dt / mj.opt.timestep):
        raise ValueError(f"dataset {ds.path}: record_every {ds.attrs['record_every']} does not match dt / timestep")
    selected = {split: select_trajectories([e["kind"] for e in ds.excitation(split)], excitation, max_trajectories,
                                           split) for split in splits}  # every selection checked before any work
    keys = state_keys(provenance["coordinates"][0], "momentum")  # every model is compared in (q, p)
    reduced = keys[0] == "q_ind"
    joints = list(ds.attrs["independent_joints"] if reduced else ds.attrs["joint_names"])
    learned = _load_models(runs, ds, keys, device)
    protocol = _protocol(runs, ds)
    duration = (len(ds.time(splits[0])) - 1) * ds.dt
    extra = target_horizons(protocol, duration)
    mechanics = Mechanics(mj, reduced=reduced)
    needed = [k for m in learned.values() for k in state_keys(keys[0], m.state)]
    inputs = [_split_inputs(ds, split, indices, [*keys, *needed], horizons_s, extra)
              for split, indices in selected.items()]
    predicted, floors, energies, seconds = rollouts(ds, inputs, keys, learned, mechanics)
    split_results = {inp.split: evaluate_split(ds, inp, keys, learned, predicted[inp.split], floors[inp.split],
                                               energies[inp.split], joints, mechanics) for inp in inputs}
    identified = _identified(runs, ds, mj, reduced)
    results: dict[str, Any] = {
        "schema_version": EVALUATION_SCHEMA,
        "runs_dir": str(runs_dir),
        "created_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "dataset": _dataset_record(ds, provenance, keys, joints),
        "protocol": {**protocol, "splits": list(splits),
                     "excitation": list(excitation) if excitation else None, "max_trajectories": max_trajectories,
                     "horizons_requested_s": list(horizons_s), "reference_horizon_s": REFERENCE_HORIZON_S,
                     "target_ratio": TARGET_RATIO, "paper_target_ratio": PAPER_TARGET_RATIO,
                     "perturbation": PERTURBATION, "energy_floor": ENERGY_FLOOR},
        "models": {r.name: _model_record(r) for r in runs},
        "splits": {s: r.record for s, r in split_results.items()},
        "rollout_seconds": seconds,
        "identified": identified,
        "notes": _notes(split_results, protocol["paper"], excitation, reduced, identified),
        "targets": [],  # judged by evaluate_runs on the finished record
        "figures": _write_figures(runs_dir / FIGURES_DIR, runs, split_results, identified, joints),
    }
    return results


def _notes(split_results: Mapping[str, SplitResult], paper: bool, excitation: Sequence[str] | None, reduced: bool,
           identified: Mapping) -> list[str]:
    notes = []
    for split, res in split_results.items():
        for h in res.record["horizons"]:
            if h["clipped"]:
                notes.append(f"{split}: the {h['requested_s']:g} s horizon is clipped to the trajectories' "
                             f"{h['seconds']:g} s.")
    if paper and excitation is None:
        notes.append("paper protocol without an excitation filter: the paper evaluates free responses "
                     "(--excitation free,free_velocity).")
    if reduced:
        notes.append("errors are in the independent coordinates (q_ind, p_ind) the runs learned; energies map them "
                     "to the full joints through the joint equalities.")
    if identified and reduced:
        notes.append("identified parameters of dependent joints are reported but not separately identifiable in "
                     "reduced coordinates (only A^T X A is).")
    notes.append(f"relative energy error divides by max(|H|, {ENERGY_FLOOR:g} x the trajectory's peak |H|).")
    return notes
