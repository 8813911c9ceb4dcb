"""A folder of runs (``runs/<dataset>/<learner>/``) as one object: its runs, the one dataset they
were trained on and its coordinates, MuJoCo's mechanics in them, the loaded and checked learners,
their rollouts from recorded initial states, MuJoCo's floors from the same states, and where all
of it came from. The evaluation and the replay both read a folder through ``RunsFolder``.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from pipeline import learners
from pipeline.data import sensors
from pipeline.data.dataset import Coordinates, Dataset, coordinates, sha256
from pipeline.sim import constraints, floors
from pipeline.sim.mechanics import Mechanics
from pipeline.sim.models import from_xml
from pipeline.training import fitted
from pipeline.training.checkpoint import (
    CHECKPOINT,
    RUN_JSON,
    check_compatible,
    load_checkpoint,
    load_learner,
    upgrade_train_config,
)
from pipeline.training.predictions import learned_energy, predict, state_from_velocity


@dataclasses.dataclass(frozen=True)
class Run:
    """A run folder with its ``run.json``."""

    name: str  # folder name: a label only, nothing is read from it
    path: Path
    record: dict

    @property
    def train_config(self) -> dict[str, Any]:
        return upgrade_train_config(self.record["train_config"])

    @property
    def kind(self) -> str:
        return self.train_config["kind"]

    @property
    def family(self) -> str:
        """``plain``, ``hamiltonian`` or ``physical``: the learner class's own metadata; ``mjcf`` for a
        fitted MJCF (``sysid``)."""
        return fitted.FAMILY if self.kind == fitted.KIND else learners.LEARNERS[self.kind].family

    @property
    def coordinate_system(self) -> str:
        """``independent`` or ``full``: the coordinates it learned in, as its record says.

        Records written before the system itself was recorded name only the arrays the run read;
        theirs is independent where that array is the independent coordinates' ``q_ind``.
        """
        dataset = self.record["dataset"]
        if "coordinate_system" in dataset:
            return dataset["coordinate_system"]["system"]
        return "independent" if dataset["coordinates"][0] == "q_ind" else "full"

    @property
    def observations(self) -> str:
        """``exact`` or ``q``: what the run trained on (``TrainConfig.observations``)."""
        return self.train_config["observations"]

    @property
    def preset(self) -> str | None:
        """The training preset (``paper``), from the record; older records say it by ``paper_table``."""
        cfg = self.train_config
        if cfg.get("preset") is not None:
            return cfg["preset"]
        return "paper" if cfg.get("paper_table") else None


def _kind_order(run: Run) -> tuple[int, str]:
    kinds = list(learners.LEARNERS)
    return (kinds.index(run.kind) if run.kind in kinds else len(kinds), run.name)


def discover_runs(runs_dir: Path, models: Sequence[str] | None = None) -> list[Run]:
    """Run folders (subfolders with a ``checkpoint.pt``) of ``runs_dir``, optionally only ``models``.

    Runs are ordered by learner kind as registered (plain, Hamiltonian, physical), then by name.

    Raises:
        ValueError: a missing folder, no runs, an unknown model folder, or a run without run.json.
    """
    runs_dir = Path(runs_dir)
    if not runs_dir.is_dir():
        raise ValueError(f"runs folder not found: {runs_dir}")
    found = sorted(p.name for p in runs_dir.iterdir() if (p / CHECKPOINT).is_file())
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
    runs = []
    for name in found:
        path = runs_dir / name
        if not (path / RUN_JSON).is_file():
            raise ValueError(f"{path} has a {CHECKPOINT} but no {RUN_JSON} (still training?): "
                             f"leave it out with --models")
        runs.append(Run(name=name, path=path, record=json.loads((path / RUN_JSON).read_text())))
    return sorted(runs, key=_kind_order)


def common_dataset(runs: Sequence[Run], runs_dir: Path) -> tuple[Path, dict]:
    """The one dataset all runs were trained on: its resolved path and run.json provenance.

    Raises:
        ValueError: runs of different datasets or coordinates, a missing dataset file, a file with a
            non-finite value anywhere, or a file whose sha256 differs from the one trained on.
    """
    by_sha: dict[str, list[Run]] = collections.defaultdict(list)
    for run in runs:
        by_sha[run.record["dataset"]["sha256"]].append(run)
    if len(by_sha) > 1:
        groups = "; ".join(f"{', '.join(r.name for r in rs)}: {rs[0].record['dataset']['path']} (sha256 {sha[:12]})"
                           for sha, rs in by_sha.items())
        raise ValueError(f"runs in {runs_dir} were trained on different datasets ({groups}): "
                         f"evaluate each dataset's runs in its own folder or pass --models")
    coords = {r.coordinate_system for r in runs}  # each run's state may differ, not its coordinates
    if len(coords) > 1:
        raise ValueError(f"runs in {runs_dir} use different coordinates {sorted(coords)}: "
                         f"their errors are not comparable")
    seen = {r.observations for r in runs}
    if len(seen) > 1:
        raise ValueError(f"runs in {runs_dir} trained on different observations {sorted(seen)}: they start their "
                         f"rollouts from different states; evaluate each kind in its own folder or pass --models")
    provenance = runs[0].record["dataset"]
    recorded = Path(provenance["path"])
    # A relative path was relative to where training ran: try here, then every folder above the runs.
    above = [] if recorded.is_absolute() else [d / recorded for d in Path(runs_dir).resolve().parents]
    candidates = [recorded, *above]
    path = next((c for c in candidates if c.is_file()), None)
    if path is None:
        raise ValueError(f"dataset {recorded} of the runs in {runs_dir} not found")
    with Dataset(path) as ds:  # a value that is not finite is named where it is, whatever else changed
        ds.check_finite()
    digest = sha256(path)
    if digest != provenance["sha256"]:
        raise ValueError(f"dataset {path} changed since training: sha256 {digest[:12]}, runs trained on "
                         f"{provenance['sha256'][:12]}")
    return path, provenance


@dataclasses.dataclass(frozen=True)
class Prediction:
    """One learner's rollout in its folder's coordinates.

    Attributes:
        q, p: (N, steps + 1, n) coordinates and momenta; NaN after a rollout diverges. A learner whose
            state is (q, q') is mapped to momenta by MuJoCo's M(q), so that every learner compares in (q, p).
        energy: (N, steps + 1) its own H along the rollout, for the learners that have one.
        seconds: the rollout's wall time.
    """

    q: np.ndarray
    p: np.ndarray
    energy: np.ndarray | None
    seconds: float


class RunsFolder:
    """A folder of runs, resolved once: its runs, their dataset, coordinates, mechanics and learners.

    Runs trained on observations (``--observations q``) are judged as a user can judge them: every
    rollout starts at record ``start_record`` (the last of ``sensors.STATE_WINDOW``) from the state
    each learner estimates from the observed angles up to it, under the observed controls, and is
    compared with the exact arrays from that record on (``read``). The floor is then MuJoCo itself from
    the same estimate. A learner's own momentum is not MuJoCo's there, so its p is MuJoCo's M(q) times
    the rate of its predicted q (central differences).

    Args:
        path: the folder, one subfolder per run (``checkpoint.pt`` and ``run.json``).
        models: only these run folders (by name); default all.
        device: torch device of the learners.

    Attributes:
        path, runs: the folder and its runs (ordered by learner kind as registered).
        ds: the dataset every run was trained on (found, unchanged since, every value finite).
        trained_on: its provenance as the runs recorded it (path, sha256, model, coordinates, ...).
        coordinates: the coordinate system the runs learned in.
        mechanics: MuJoCo's mechanics of the dataset's model in those coordinates.
        learners: {run name: the loaded learner, checked against the dataset's dimensions}.

    Raises:
        ValueError: no runs, unknown model folders, runs of different datasets or coordinates, a
            dataset that cannot be found, has changed or holds non-finite values, or a checkpoint
            that does not fit it (one-line messages).
    """

    def __init__(self, path: Path, *, models: Sequence[str] | None = None, device: str = "cpu"):
        self.path = Path(path)
        self.runs = discover_runs(self.path, models)
        data_path, self.trained_on = common_dataset(self.runs, self.path)
        self._start: tuple[tuple, dict[str, np.ndarray]] | None = None  # the last _initial read
        self.ds = Dataset(data_path)
        self.observed = self.runs[0].observations == "q"
        self.start_record = sensors.STATE_WINDOW - 1 if self.observed else 0
        self.coordinates: Coordinates = coordinates(self.ds, self.runs[0].coordinate_system)
        mj = from_xml(self.ds.model_xml)
        if int(self.ds.attrs["record_every"]) != round(self.ds.dt / mj.opt.timestep):
            raise ValueError(f"dataset {self.ds.path}: record_every {self.ds.attrs['record_every']} does not match "
                             f"dt / timestep")
        self.mechanics = Mechanics(mj, reduced=self.coordinates.reduced)
        self.learners: dict[str, learners.Learner] = {}
        self.fitted: dict[str, mujoco.MjModel] = {}  # fitted MJCFs (sysid), rolled out by MuJoCo itself
        for run in self.runs:
            if run.kind == fitted.KIND:
                payload = load_checkpoint(run.path / CHECKPOINT)
                check_compatible(payload, self.ds, self.coordinates.keys())
                self.fitted[run.name] = from_xml(payload["xml"])
                continue
            model, payload = load_learner(run.path, device=device)
            check_compatible(payload, self.ds, self.coordinates.keys())
            self.learners[run.name] = model.eval()

    def __enter__(self) -> RunsFolder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.ds.close()

    @property
    def mj(self):
        """The dataset's compiled model (energies on)."""
        return self.mechanics.mj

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
        the recorded energies; each (N, T[, dim])."""
        names = [*self.coordinates.keys(), *self.state_keys(), "ctrl", "q", "qdot", "energy_kinetic",
                 "energy_potential"]
        return self.ds.read(split, list(dict.fromkeys(names)), trajectories=indices,
                            samples=slice(self.start_record, None))

    def state_keys(self) -> list[str]:
        """Every array the learners' states and rates are read from (each in its own state kind); none
        where they start from observations."""
        if self.observed:
            return []
        return list(dict.fromkeys(k for m in self.learners.values() for k in self.coordinates.keys(m.state)))

    def _observed_initial(self, selection: Mapping[str, np.ndarray], steps: int) -> dict[str, np.ndarray]:
        """The states estimated at ``start_record`` from the observed angles up to it, in every joint's
        coordinates (``q``, ``qdot``) and the folder's (``q_est``, ``qdot_est``), and the observed
        controls from there on."""
        t0 = self.start_record
        q_key = "q_obs_ind" if self.coordinates.reduced else "q_obs"
        missing = [k for k in (q_key, "ctrl_obs") if k not in self.ds.arrays_in[self.ds.splits[0]]]
        if missing:
            raise ValueError(f"{self.ds.path} has no {missing[0]}: the runs trained on observations")
        parts = [self.ds.read(split, list(dict.fromkeys(["q_obs", q_key, "ctrl_obs"])),
                              trajectories=np.asarray(idx), samples=slice(0, t0 + steps + 1))
                 for split, idx in selection.items()]
        joined = {k: np.concatenate([a[k] for a in parts]) for k in parts[0]}
        out = {}
        for key, (q_name, v_name) in (("q_obs", ("q", "qdot")), (q_key, ("q_est", "qdot_est"))):
            out[q_name], out[v_name] = sensors.estimate_state(joined[key][:, : t0 + 1], self.ds.dt, at=t0)
        out["ctrl"] = joined["ctrl_obs"][:, t0:]
        return out

    def _initial(self, selection: Mapping[str, np.ndarray], steps: int) -> dict[str, np.ndarray]:
        """The selected trajectories' first records and their ``steps + 1`` controls (the last one is
        held after the last record: MuJoCo's rollout takes it, a learner's does not), the splits
        concatenated."""
        key = (tuple((split, tuple(int(i) for i in idx)) for split, idx in selection.items()), steps)
        if self._start is not None and self._start[0] == key:  # the floors start where the learners did
            return self._start[1]
        if self.observed:
            self._start = (key, self._observed_initial(selection, steps))
            return self._start[1]
        keys = [*self.state_keys(), "q", "qdot"]
        parts = [(self.ds.read(split, [*keys, "ctrl"], trajectories=np.asarray(idx), samples=slice(0, steps + 1)))
                 for split, idx in selection.items()]
        out = {k: np.concatenate([a[k][:, 0] for a in parts]) for k in keys}
        out["ctrl"] = np.concatenate([a["ctrl"] for a in parts])
        self._start = (key, out)
        return out

    @staticmethod
    def _split_back(selection: Mapping[str, np.ndarray], values: np.ndarray) -> dict[str, np.ndarray]:
        bounds = np.cumsum([0] + [len(idx) for idx in selection.values()])
        return {split: values[bounds[k] : bounds[k + 1]] for k, split in enumerate(selection)}

    def rollout(self, split: str, indices: np.ndarray, steps: int) -> dict[str, Prediction]:
        """Every learner rolled out over ``steps`` records from each selected trajectory's recorded
        initial state under its recorded controls: {run name: Prediction}."""
        return self.rollouts({split: indices}, steps)[split]

    def rollouts(self, selection: Mapping[str, np.ndarray], steps: int) -> dict[str, dict[str, Prediction]]:
        """``rollout`` of several splits at once, {split: {run name: Prediction}}.

        The splits go through one batched rollout per learner (a learned rollout's per-step cost is
        Python's, whatever the batch), then are split back.
        """
        start = self._initial(selection, steps)
        dt, out = self.ds.dt, {split: {} for split in selection}
        for name, model in self.learners.items():
            t0 = time.perf_counter()
            if self.observed:
                x0 = state_from_velocity(model, start["q_est"], start["qdot_est"])
            else:
                qk, sk = self.coordinates.keys(model.state)[:2]
                x0 = np.concatenate([start[qk], start[sk]], axis=-1)
            pred = predict(model, x0, start["ctrl"][:, :steps], dt)
            seconds = time.perf_counter() - t0
            n = pred.shape[-1] // 2
            own = learned_energy(model, pred) if model.has_hamiltonian else None
            if self.observed:  # its own momentum is not MuJoCo's: M(q) times the rate of its q
                q = pred[..., :n]
                pred = np.concatenate([q, self._momenta(q, np.gradient(q, dt, axis=1))], axis=-1)
            elif model.state == "velocity":
                pred = np.concatenate([pred[..., :n], self._momenta(pred[..., :n], pred[..., n:])], axis=-1)
            self._put(out, selection, name, pred, own, seconds)
        for name, mj in self.fitted.items():
            t0 = time.perf_counter()
            qpos, qvel = fitted.rollout(mj, start["q"], start["qdot"], start["ctrl"][:, : steps + 1],
                                        int(self.ds.attrs["record_every"]))
            q, v = self._in_coordinates(qpos, qvel)
            self._put(out, selection, name, np.concatenate([q, self._momenta(q, v)], axis=-1), None,
                      time.perf_counter() - t0)
        return out

    def _put(self, out: dict, selection: Mapping[str, np.ndarray], name: str, pred: np.ndarray,
             own: np.ndarray | None, seconds: float) -> None:
        """One source's batched (q, p) rollout split back into its splits' Predictions."""
        n = pred.shape[-1] // 2
        pieces = self._split_back(selection, pred)
        energies = self._split_back(selection, own) if own is not None else {}
        share = seconds / len(pred)  # each split's part of the one batched rollout
        for split, piece in pieces.items():
            out[split][name] = Prediction(q=piece[..., :n], p=piece[..., n:], energy=energies.get(split),
                                          seconds=share * len(piece))

    def _in_coordinates(self, qpos: np.ndarray, qvel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every joint's (..., nq) q and (..., nv) q' in the folder's coordinates (the independent joints'
        columns where it is reduced)."""
        if not self.coordinates.reduced:
            return qpos, qvel
        red = constraints.reduction(self.mj)
        return qpos[..., self.mj.jnt_qposadr[red.independent]], qvel[..., self.mj.jnt_dofadr[red.independent]]

    def _momenta(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """MuJoCo's momenta of (..., n) coordinates and velocities; NaN where either is not finite."""
        n = q.shape[-1]
        flat_q, flat_v = q.reshape(-1, n), v.reshape(-1, n)
        finite = np.isfinite(flat_q).all(-1) & np.isfinite(flat_v).all(-1)
        momenta = np.full(flat_q.shape, np.nan)
        momenta[finite] = self.mechanics.momenta(flat_q[finite], flat_v[finite])
        return momenta.reshape(q.shape)

    def floor_rollouts(self, selection: Mapping[str, np.ndarray],
                       steps: int) -> dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]:
        """MuJoCo's floors (``pipeline.sim.floors``) from the same initial states and controls, in the
        folder's coordinates: {split: {floor name: (q, p)}}, each (N, steps + 1, n)."""
        start = self._initial(selection, steps)
        floor = floors.estimate_floor if self.observed else floors.floor_rollouts
        rolled = floor(self.ds.model_xml, start["q"], start["qdot"], start["ctrl"],
                       int(self.ds.attrs["record_every"]), reduced=self.coordinates.reduced)
        out: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {split: {} for split in selection}
        for name, (q, p) in rolled.items():
            for split, (qs, ps) in zip(selection, zip(self._split_back(selection, q).values(),
                                                      self._split_back(selection, p).values(), strict=True),
                                       strict=True):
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

    def provenance(self) -> dict[str, Any]:
        """Where the folder's results come from: the dataset (as trained on, and where it was found
        now), its coordinates, and each run's kind, checkpoint (path and sha256) and config."""
        runs = {run.name: {"kind": run.kind, "checkpoint": str(run.path / CHECKPOINT),
                           "checkpoint_sha256": sha256(run.path / CHECKPOINT), "train_config": run.train_config}
                for run in self.runs}
        return {"dataset": {**self.trained_on, "resolved_path": str(self.ds.path),
                            "coordinate_system": self.coordinates.to_dict()}, "runs": runs}
