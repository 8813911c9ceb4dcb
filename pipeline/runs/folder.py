"""A folder of runs (``runs/<dataset>/<learner>/``) as one object: its runs, the one dataset they were
trained on and its coordinates, MuJoCo's mechanics in them, each run's model loaded through its kind,
their rollouts from the same starts, MuJoCo's floors from those starts, and where all of it came from.
The evaluation and the replay both read a folder through ``RunsFolder``.
"""

from __future__ import annotations

import collections
import dataclasses
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.data import sensors
from pipeline.data.dataset import Coordinates, Dataset, coordinates, sha256
from pipeline.data.schema import CTRL_OBS, Q_OBS, Q_OBS_IND
from pipeline.records.run import RUN_JSON, RunRecord, read_run
from pipeline.runs import estimate
from pipeline.runs.checkpoint import CHECKPOINT, check_dimensions, read_checkpoint
from pipeline.runs.kind import Frame, Prediction, Predictor, Registry, RolloutStart
from pipeline.runs.options import OBSERVED
from pipeline.sim import constraints, floors, simulate
from pipeline.sim.mechanics import Mechanics
from pipeline.sim.models import from_xml


@dataclasses.dataclass(frozen=True)
class Run:
    """A run folder with its ``run.json``."""

    name: str  # folder name: a label only, nothing is read from it
    path: Path
    record: RunRecord

    @property
    def kind(self) -> str:
        return self.record.kind


@dataclasses.dataclass(frozen=True)
class Runs:
    """What a folder holds: the runs that can be read, and every other run folder with why it cannot."""

    runs: tuple[Run, ...]
    skipped: Mapping[str, str]  # folder name -> why it is left out


def _unreadable(path: Path) -> str | None:
    """Why a run folder cannot be judged, or None."""
    if not (path / RUN_JSON).is_file():
        return f"it has a {CHECKPOINT} but no {RUN_JSON} (still training, or interrupted)"
    if not (path / CHECKPOINT).is_file():
        return f"it has no {CHECKPOINT}: its run failed ({read_run(path).stopped})"
    return None


def discover_runs(runs_dir: Path, kinds: Registry, models: Sequence[str] | None = None) -> Runs:
    """The run folders (subfolders with a ``checkpoint.pt`` or a ``run.json``) of ``runs_dir``, optionally
    only ``models``; those that cannot be judged (a failed run, one still training) are named with why.

    Runs are ordered by kind as registered (plain, Hamiltonian, physical, MJCF), then by name.

    Raises:
        ValueError: a missing folder, no readable run, an unknown model folder, or a run of an unknown kind.
    """
    runs_dir = Path(runs_dir)
    if not runs_dir.is_dir():
        raise ValueError(f"runs folder not found: {runs_dir}")
    found = sorted(p.name for p in runs_dir.iterdir() if (p / CHECKPOINT).is_file() or (p / RUN_JSON).is_file())
    if not found:
        raise ValueError(f"no runs in {runs_dir}: no subfolder has a {CHECKPOINT}")
    if models is not None:
        wanted = list(dict.fromkeys(models))
        unknown = [m for m in wanted if m not in found]
        if not wanted:
            raise ValueError(f"no model folders given: pass some of {found}, or none for all")
        if unknown:
            raise ValueError(f"unknown model folder(s) {unknown} in {runs_dir}: it has {found}")
        found = wanted
    runs, skipped = [], {}
    for name in found:
        path = runs_dir / name
        why = _unreadable(path)
        if why is not None:
            skipped[name] = why
            continue
        record = read_run(path)
        if record.kind not in kinds:
            raise ValueError(f"{path}: a run of kind {record.kind!r}, which is not one of {', '.join(kinds)}")
        runs.append(Run(name=name, path=path, record=record))
    if not runs:
        raise ValueError(f"no run in {runs_dir} can be judged: " + "; ".join(f"{n}: {w}" for n, w in skipped.items()))
    return Runs(tuple(sorted(runs, key=lambda r: (kinds.order(r.kind), r.name))), skipped)


def common_dataset(runs: Sequence[Run], runs_dir: Path) -> Path:
    """The one dataset all runs were trained on, found and checked: its resolved path.

    Raises:
        ValueError: runs of different datasets, coordinates or observations, a missing dataset file, a file
            with a non-finite value anywhere, or a file whose sha256 differs from the one trained on.
    """
    by_sha: dict[str, list[Run]] = collections.defaultdict(list)
    for run in runs:
        by_sha[run.record.dataset.sha256].append(run)
    if len(by_sha) > 1:
        groups = "; ".join(f"{', '.join(r.name for r in rs)}: {rs[0].record.dataset.path} (sha256 {sha[:12]})"
                           for sha, rs in by_sha.items())
        raise ValueError(f"runs in {runs_dir} were trained on different datasets ({groups}): "
                         f"evaluate each dataset's runs in its own folder or pass --models")
    coords = {r.record.coordinate_system for r in runs}  # each run's state may differ, not its coordinates
    if len(coords) > 1:
        raise ValueError(f"runs in {runs_dir} use different coordinates {sorted(coords)}: "
                         f"their errors are not comparable")
    seen = {r.record.observations for r in runs}
    if len(seen) > 1:
        raise ValueError(f"runs in {runs_dir} trained on different observations {sorted(seen)}: they start their "
                         f"rollouts from different states; evaluate each kind in its own folder or pass --models")
    trained_on = runs[0].record.dataset
    recorded = Path(trained_on.path)
    # A relative path was relative to where training ran: try here, then every folder above the runs.
    above = [] if recorded.is_absolute() else [d / recorded for d in Path(runs_dir).resolve().parents]
    path = next((c for c in [recorded, *above] if c.is_file()), None)
    if path is None:
        raise ValueError(f"dataset {recorded} of the runs in {runs_dir} not found")
    with Dataset(path) as ds:  # a value that is not finite is named where it is, whatever else changed
        ds.check_finite()
    digest = sha256(path)
    if digest != trained_on.sha256:
        raise ValueError(f"dataset {path} changed since training: sha256 {digest[:12]}, runs trained on "
                         f"{trained_on.sha256[:12]}")
    return path


class RunsFolder:
    """A folder of runs, resolved once: its runs, their dataset, coordinates and mechanics, and each run's
    model loaded through its kind.

    Runs trained on observations (``--observations q``) are judged as a user can judge them: every
    rollout starts at record ``start_record``, the end of an observed prefix of ``estimate.PREFIX_S``, from
    the state each model estimates by fitting its own rollout to the prefix's observed angles under the
    observed controls (``estimate.fit_start``), and is compared with the exact arrays from that record on
    (``read``). The floor (``floors.FROM_ESTIMATE``) is MuJoCo itself with the same estimator; beside it,
    MuJoCo from the smoother's estimate at that record (``floors.FROM_SMOOTHER``), what the noise costs a
    start read off the last few records alone.

    Args:
        path: the folder, one subfolder per run (``checkpoint.pt`` and ``run.json``).
        kinds: the registry the runs' kinds are loaded through (``pipeline.kinds.REGISTRY``).
        models: only these run folders (by name); default all.
        device: torch device of the learners.

    Attributes:
        path, runs: the folder and its runs (ordered by kind as registered).
        device: the torch device the learners were loaded on.
        skipped: {folder name: why it is left out} for every run folder that cannot be judged.
        ds: the dataset every run was trained on (found, unchanged since, every value finite).
        coordinates: the coordinate system the runs learned in.
        frame: MuJoCo's mechanics of the dataset's model in those coordinates, the record interval.
        models: {run name: its loaded model, checked against the dataset's dimensions}.

    Raises:
        ValueError: no runs, unknown model folders, runs of different datasets or coordinates, a
            dataset that cannot be found, has changed or holds non-finite values, or a run that does
            not fit it (one-line messages).
    """

    def __init__(self, path: Path, kinds: Registry, *, models: Sequence[str] | None = None, device: str = "cpu"):
        self.path, self.device = Path(path), device
        found = discover_runs(self.path, kinds, models)
        self.runs, self.skipped = found.runs, found.skipped
        data_path = common_dataset(self.runs, self.path)
        self._start: tuple[tuple, RolloutStart] | None = None  # the last _initial read
        self.ds = Dataset(data_path)
        self.observed = self.runs[0].record.observations == OBSERVED
        self.start_record = estimate.prefix_records(self.ds.dt) if self.observed else 0
        self.coordinates: Coordinates = coordinates(self.ds, self.runs[0].record.coordinate_system)
        mj = from_xml(self.ds.model_xml)
        if int(self.ds.attrs["record_every"]) != round(self.ds.dt / mj.opt.timestep):
            raise ValueError(f"dataset {self.ds.path}: record_every {self.ds.attrs['record_every']} does not match "
                             f"dt / timestep")
        self.frame = Frame(mechanics=Mechanics(mj, reduced=self.coordinates.reduced), coordinates=self.coordinates,
                           dt=self.ds.dt, record_every=int(self.ds.attrs["record_every"]))
        self.models: dict[str, Predictor] = {}
        for run in self.runs:
            checkpoint = read_checkpoint(run.path / CHECKPOINT)
            check_dimensions(checkpoint.n, checkpoint.m, checkpoint.trained_on.model_name, self.ds,
                             self.coordinates.keys())
            self.models[run.name] = kinds[run.kind].load(checkpoint, run.record, device=device)

    def __enter__(self) -> RunsFolder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.ds.close()

    @property
    def mj(self):
        """The dataset's compiled model (energies on)."""
        return self.frame.mj

    @property
    def mechanics(self) -> Mechanics:
        return self.frame.mechanics

    @property
    def dt(self) -> float:
        """The dataset's record interval (s)."""
        return self.ds.dt

    @property
    def conservative(self) -> bool:
        """Whether the dataset was made under the conservative protocol (``DataConfig.conservative``)."""
        return self.ds.conservative

    @property
    def constraint_matrix(self) -> np.ndarray | None:
        """A (n_full, n) with q_full = A q in the folder's coordinates, or None in full coordinates."""
        return self.ds.root("constraint_matrix") if self.coordinates.reduced else None

    def excitation_kinds(self, split: str) -> list[str]:
        """Each trajectory's excitation kind in ``split`` (free, noise, chirp, ...)."""
        return [e["kind"] for e in self.ds.excitation(split)]

    def duration(self, split: str) -> float:
        """The length of ``split``'s trajectories (s)."""
        return (len(self.ds.time(split)) - 1) * self.ds.dt

    def read(self, split: str, indices: np.ndarray) -> dict[str, np.ndarray]:
        """The selected trajectories' arrays a comparison in the folder's coordinates needs: (q, p) and
        their rates, every learner's own state and rate, the controls, every joint's q and q', and
        the recorded energies; each (N, T[, dim]). From a file of recorded logs (no truth), the same arrays
        made from the observations (``observed_truth``)."""
        if self.ds.observation_only:
            return self.observed_truth(split, indices)
        names = [*self.coordinates.keys(), *self.state_keys(), "ctrl", "q", "qdot", "energy_kinetic",
                 "energy_potential"]
        return self.ds.read(split, list(dict.fromkeys(names)), trajectories=indices,
                            samples=slice(self.start_record, None))

    def observed_truth(self, split: str, indices: np.ndarray) -> dict[str, np.ndarray]:
        """What a file without truth (recorded logs) judges against, in ``read``'s keys, from the judged start on:
        q is the observed q itself, so that every error includes the sensors' noise (``least_squares.noise_sigma``
        estimates it); q' is the smoother's (``sensors.smoothed_states``), p MuJoCo's M(q) q' of the observed q
        and that q', their rates its differences; the energies MuJoCo's at those states; the controls as
        observed."""
        q_key = Q_OBS_IND if self.coordinates.reduced else Q_OBS
        a = self.ds.read(split, list(dict.fromkeys([Q_OBS, q_key, CTRL_OBS])), trajectories=indices)
        dt = self.ds.dt
        q, v = a[q_key], sensors.smoothed_states(a[q_key], dt)[1]
        v_all = v if q_key == Q_OBS else sensors.smoothed_states(a[Q_OBS], dt)[1]
        p = self.frame.momenta(q, v)
        motion = self.mechanics.motion(q, p, a[CTRL_OBS])
        qk, pk, qdk, pdk = self.coordinates.keys()
        out = {qk: q, pk: p, qdk: v, pdk: np.gradient(p, dt, axis=1), "ctrl": a[CTRL_OBS], "q": a[Q_OBS],
               "qdot": v_all, "energy_kinetic": motion.kinetic,
               "energy_potential": motion.potential}
        return {k: v[:, self.start_record:] for k, v in out.items()}

    def state_keys(self) -> list[str]:
        """Every array the models' own states and rates are read from (each in its own state kind); none
        where they start from observations."""
        if self.observed:
            return []
        states = [m.state for m in self.models.values() if m.state is not None]
        return list(dict.fromkeys(k for state in states for k in self.coordinates.keys(state)))

    def _observed_initial(self, selection: Mapping[str, np.ndarray], steps: int) -> RolloutStart:
        """The smoother's states at ``start_record`` from the observed angles up to it, in every joint's
        coordinates and the folder's, with the observed controls from there on, and the observed prefix."""
        t0 = self.start_record
        q_key = Q_OBS_IND if self.coordinates.reduced else Q_OBS
        missing = [k for k in (q_key, CTRL_OBS) if k not in self.ds.arrays_in[self.ds.splits[0]]]
        if missing:
            raise ValueError(f"{self.ds.path} has no {missing[0]}: the runs trained on observations")
        parts = [self.ds.read(split, list(dict.fromkeys([Q_OBS, q_key, CTRL_OBS])),
                              trajectories=np.asarray(idx), samples=slice(0, t0 + steps + 1))
                 for split, idx in selection.items()]
        joined = {k: np.concatenate([a[k] for a in parts]) for k in parts[0]}
        window = slice(t0 + 1 - sensors.STATE_WINDOW, t0 + 1)
        qpos, qvel = sensors.estimate_state(joined[Q_OBS][:, window], self.ds.dt, at=sensors.STATE_WINDOW - 1)
        estimate_at = sensors.estimate_state(joined[q_key][:, window], self.ds.dt, at=sensors.STATE_WINDOW - 1)
        first = slice(0, sensors.STATE_WINDOW)  # the prefix fit's first guess: the smoother at its first record
        prefix = RolloutStart(qpos=sensors.estimate_state(joined[Q_OBS][:, first], self.ds.dt)[0],
                       qvel=sensors.estimate_state(joined[Q_OBS][:, first], self.ds.dt)[1], arrays={},
                       estimate=sensors.estimate_state(joined[q_key][:, first], self.ds.dt), ctrl=joined[CTRL_OBS])
        return RolloutStart(qpos=qpos, qvel=qvel, arrays={}, estimate=estimate_at, ctrl=joined[CTRL_OBS][:, t0:],
                     prefix=prefix, observed=joined[q_key][:, : t0 + 1])

    def _full(self, guess: RolloutStart, q: np.ndarray, v: np.ndarray,
              rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Every joint's state of the guess's trajectories ``rows`` (default all) with the folder's coordinates
        set to (q, q') and the equalities to the rest."""
        if not self.coordinates.reduced:
            return q, v
        rows = np.arange(len(guess.qpos)) if rows is None else rows
        qpos, qvel = guess.qpos[rows], guess.qvel[rows]
        red = constraints.reduction(self.mj)
        qpos[:, self.mj.jnt_qposadr[red.independent]] = q
        qvel[:, self.mj.jnt_dofadr[red.independent]] = v
        return constraints.project(self.mj, red, qpos, qvel)

    def _fitted_start(self, roll, start: RolloutStart, eps: float = estimate.EPS) -> RolloutStart:
        """The prefix's first record's state that ``roll`` (a RolloutStart, records -> q) best fits the prefix from,
        as a RolloutStart of the whole rollout from that record (``estimate.fit_start``)."""
        t0, guess = self.start_record, start.prefix

        def prefix_rollout(q: np.ndarray, v: np.ndarray, rows: np.ndarray) -> np.ndarray:
            qpos, qvel = self._full(guess, q, v, rows)
            return roll(RolloutStart(qpos=qpos, qvel=qvel, arrays={}, estimate=(q, v),
                                     ctrl=guess.ctrl[rows, : t0 + 1]), t0)

        q0, v0 = estimate.fit_start(prefix_rollout, start.observed, *guess.estimate, eps=eps)
        qpos, qvel = self._full(guess, q0, v0)
        return RolloutStart(qpos=qpos, qvel=qvel, arrays={}, estimate=(q0, v0), ctrl=guess.ctrl)

    def _model_rollout(self, model: Predictor, start: RolloutStart, steps: int) -> Prediction:
        """A model's rollout from ``start``; from observations, from its own estimate of the prefix, cut at the
        judged start (its time is the estimate's and the rollout's)."""
        if start.prefix is None:
            return model.rollout(start, steps, self.frame)
        t0 = self.start_record
        t_start = time.perf_counter()
        fitted = self._fitted_start(lambda rows, k: model.rollout(rows, k, self.frame).q, start,
                                    eps=model.difference_step)
        pred = model.rollout(fitted, t0 + steps, self.frame)
        return Prediction(q=pred.q[:, t0:], p=pred.p[:, t0:],
                          energy=None if pred.energy is None else pred.energy[:, t0:],
                          seconds=time.perf_counter() - t_start)

    def _initial(self, selection: Mapping[str, np.ndarray], steps: int) -> RolloutStart:
        """The selected trajectories' starts and their ``steps + 1`` controls, the splits concatenated."""
        key = (tuple((split, tuple(int(i) for i in idx)) for split, idx in selection.items()), steps)
        if self._start is not None and self._start[0] == key:  # the floors start where the models did
            return self._start[1]
        if self.observed:
            start = self._observed_initial(selection, steps)
        else:
            keys = [*self.state_keys(), "q", "qdot"]
            parts = [self.ds.read(split, [*keys, "ctrl"], trajectories=np.asarray(idx), samples=slice(0, steps + 1))
                     for split, idx in selection.items()]
            first = {k: np.concatenate([a[k][:, 0] for a in parts]) for k in keys}
            start = RolloutStart(qpos=first["q"], qvel=first["qdot"], arrays=first, estimate=None,
                          ctrl=np.concatenate([a["ctrl"] for a in parts]))
        self._start = (key, start)
        return start

    @staticmethod
    def _split_back(selection: Mapping[str, np.ndarray], values: np.ndarray) -> dict[str, np.ndarray]:
        bounds = np.cumsum([0] + [len(idx) for idx in selection.values()])
        return {split: values[bounds[k] : bounds[k + 1]] for k, split in enumerate(selection)}

    def rollout(self, split: str, indices: np.ndarray, steps: int) -> dict[str, Prediction]:
        """Every model rolled out over ``steps`` records from each selected trajectory's start under its
        controls: {run name: Prediction}."""
        return self.rollouts({split: indices}, steps)[split]

    def rollouts(self, selection: Mapping[str, np.ndarray], steps: int,
                 names: Sequence[str] | None = None) -> dict[str, dict[str, Prediction]]:
        """``rollout`` of several splits at once, {split: {run name: Prediction}}, of every model or of
        ``names``.

        The splits go through one batched rollout per model (a learned rollout's per-step cost is
        Python's, whatever the batch), then are split back.
        """
        start = self._initial(selection, steps)
        out: dict[str, dict[str, Prediction]] = {split: {} for split in selection}
        for name in self.models if names is None else names:
            pred = self._model_rollout(self.models[name], start, steps)
            qs, ps = self._split_back(selection, pred.q), self._split_back(selection, pred.p)
            energies = self._split_back(selection, pred.energy) if pred.energy is not None else {}
            share = pred.seconds / len(pred.q)  # each split's part of the one batched rollout
            for split in selection:
                out[split][name] = Prediction(q=qs[split], p=ps[split], energy=energies.get(split),
                                              seconds=share * len(qs[split]))
        return out

    def floor_rollouts(self, selection: Mapping[str, np.ndarray],
                       steps: int) -> dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]:
        """MuJoCo's floors (``pipeline.sim.floors``) from the same starts and controls, in the folder's
        coordinates: {split: {floor name: (q, p)}}, each (N, steps + 1, n)."""
        start = self._initial(selection, steps)
        xml, every, reduced = self.ds.model_xml, self.frame.record_every, self.coordinates.reduced
        if self.ds.observation_only:  # the file's MJCF is the user's model, not the finger's truth: no floor
            return {split: {} for split in selection}
        if self.observed:
            truth = from_xml(xml)

            def roll(rows: RolloutStart, k: int) -> np.ndarray:
                states = floors.mujoco_rollout(truth, rows.qpos, rows.qvel, rows.ctrl[:, : k + 1], every,
                                               project=True)
                layout = simulate.state_layout(truth)
                return self.frame.in_coordinates(states[..., slice(*layout["qpos"])],
                                                 states[..., slice(*layout["qvel"])])[0]

            fitted, t0 = self._fitted_start(roll, start), self.start_record
            q, p = floors.mujoco_floor(xml, fitted.qpos, fitted.qvel, fitted.ctrl, every, reduced=reduced,
                                       project=True)
            rolled = {floors.FROM_ESTIMATE: (q[:, t0:], p[:, t0:]),
                      **floors.estimate_floor(xml, start.qpos, start.qvel, start.ctrl, every, reduced=reduced,
                                              name=floors.FROM_SMOOTHER)}
        else:
            rolled = floors.floor_rollouts(xml, start.qpos, start.qvel, start.ctrl, every, reduced=reduced)
        out: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {split: {} for split in selection}
        for name, (q, p) in rolled.items():
            for split, qs, ps in zip(selection, self._split_back(selection, q).values(),
                                     self._split_back(selection, p).values(), strict=True):
                out[split][name] = (qs, ps)
        return out

    def mujoco_states(self, prediction: Prediction) -> tuple[np.ndarray, np.ndarray]:
        """A prediction's (N, T, nq) qpos and (N, T, nv) qvel, through the coordinates' map to MuJoCo's."""
        n, lead, mj = prediction.q.shape[-1], prediction.q.shape[:-1], self.mj
        q, p = prediction.q.reshape(-1, n), prediction.p.reshape(-1, n)
        finite = np.isfinite(q).all(-1) & np.isfinite(p).all(-1)  # a diverged rollout stays NaN
        qpos, qvel = np.full((len(q), mj.nq), np.nan), np.full((len(q), mj.nv), np.nan)
        qpos[finite], qvel[finite] = self.mechanics.full_state(q[finite], p[finite])
        return qpos.reshape(*lead, mj.nq), qvel.reshape(*lead, mj.nv)

    def dataset_provenance(self) -> dict[str, Any]:
        """Where the folder's data comes from: the dataset as trained on, where it was found now, its coordinates."""
        return {**self.runs[0].record.dataset.to_dict(), "resolved_path": str(self.ds.path),
                "coordinate_system": self.coordinates.to_dict()}

    def run_provenance(self) -> dict[str, dict[str, Any]]:
        """Each run's kind, checkpoint (path and sha256) and config, by run name."""
        return {run.name: {"kind": run.kind, "checkpoint": str(run.path / CHECKPOINT),
                           "checkpoint_sha256": sha256(run.path / CHECKPOINT),
                           "train_config": dict(run.record.train_config)}
                for run in self.runs}
