"""Versioned, self-describing HDF5 datasets of ground-truth rollouts or recorded logs: the lazy reader.

``pipeline.data.writer`` writes every file. Layout (schema version 2, documented in docs/data.md):

    /model_xml                  the model's MJCF text (string dataset): the model as simulated, or an import's MJCF
                                as its user wrote it
    /paper_table                (750, 4) [q, p, q', p'], single-joint models only
    /constraint_matrix          (nv, n_ind) constant d q / d q_ind, affine joint equalities only
    /<split>/time               (T,) s
    /<split>/<array>            (trajectory, T, dim), or (trajectory, T) for energies; attributes
                                ``units`` and ``names`` (along the last axis), from ``pipeline.data.schema``
    /<split>/initial_state      (trajectory, nstate) ``mj_getState`` at each start; ``state_spec``
    /<split>/excitation         (trajectory,) JSON strings: kind and drawn parameters
    /<split>/q_obs, ctrl_obs    what sensors give (``--noise``, ``--encoder-resolution``): noisy, quantised
                                joint angles and the controls as observed (``pipeline.data.sensors``)
    root attributes             schema_version, model_name, model_sha256, mujoco_version, timestep,
                                record_every, integrator, seed, config (JSON), joint_names,
                                actuator_names, independent_joints, versions, created_utc; ``truth``:
                                ``simulated`` (or absent) where the exact arrays are stored, ``none``
                                in an observation-only file (``pipeline import``: a real finger's logs),
                                which holds ``q_obs``, ``q_obs_ind`` and ``ctrl_obs`` alone

``model_sha256`` means one thing in every file: the sha256 of the ``/model_xml`` text as stored (UTF-8), which
``pipeline check`` verifies.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from pipeline.data.schema import CTRL_OBS, Q_OBS, Q_OBS_IND, SCHEMA_VERSION, DatasetError
from pipeline.data.writer import write as write  # the in-memory writer, where the reader's callers look for it
from pipeline.records.run import Coordinates, TrainedOn
from pipeline.sim.plan import SPLITS, DataConfig

UPGRADABLE = (1,)  # versions ``python -m pipeline upgrade`` turns into this one
SPLIT_ARRAYS = (
    "q", "qdot", "qacc", "p", "pdot", "ctrl", "qfrc_passive", "qfrc_actuator", "qfrc_bias", "qfrc_constraint",
    "energy_kinetic", "energy_potential",
)
PER_TRAJECTORY = ("time", "excitation", "initial_state")  # a split's datasets that are not per-sample arrays


COORDINATES = ("auto", "independent", "full")
# The ``truth`` root attribute: what the file says of the simulator's exact arrays.
TRUTH_SIMULATED, TRUTH_NONE = "simulated", "none"
# What an observation-only file holds per split: the observations, and the times and provenance of its records.
OBSERVED_ARRAYS = (Q_OBS, Q_OBS_IND, CTRL_OBS)


class Dataset:
    """A lazily opened dataset file, safe to hand to DataLoader workers.

    The file is validated on construction and closed again; each process opens its own handle on
    first access, so a handle is never shared across a fork.

    Raises:
        DatasetError: a missing file, a file that is not HDF5, or another schema version.
    """

    def __init__(self, path: Path | str):
        self.path = Path(path)
        self._file: h5py.File | None = None
        self._pid: int | None = None
        if not self.path.is_file():
            raise DatasetError(f"dataset not found: {self.path}")
        try:
            with h5py.File(self.path, "r") as f:
                self.attrs = {k: _plain(v) for k, v in f.attrs.items()}
                self.splits = tuple(s for s in SPLITS if s in f)
                self.arrays_in = {s: tuple(k for k in f[s].keys() if k not in PER_TRAJECTORY)
                                  for s in self.splits}
        except OSError as err:
            raise DatasetError(f"cannot read {self.path} as HDF5: {' '.join(str(err).split())}") from None
        version = self.attrs.get("schema_version")
        if version in UPGRADABLE:
            raise DatasetError(f"{self.path} has schema_version {version}, this reader reads {SCHEMA_VERSION}: "
                               f"upgrade it with python -m pipeline upgrade --data {self.path}")
        if version != SCHEMA_VERSION:
            raise DatasetError(f"{self.path} has schema_version {version}, this reader reads {SCHEMA_VERSION}")

    def _h5(self) -> h5py.File:
        if self._file is None or self._pid != os.getpid():
            self._file, self._pid = h5py.File(self.path, "r"), os.getpid()
        return self._file

    def close(self) -> None:
        if self._file is not None and self._pid == os.getpid():
            self._file.close()
        self._file = None

    def __enter__(self) -> Dataset:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_file"], state["_pid"] = None, None  # workers reopen
        return state

    @property
    def observation_only(self) -> bool:
        """Whether the file declares that it holds no simulator truth (``truth: none``): a real finger's logs."""
        return self.attrs.get("truth", TRUTH_SIMULATED) == TRUTH_NONE

    @property
    def config(self) -> DataConfig:
        """The simulation's config; an observation-only file was not simulated and has none.

        Raises:
            DatasetError: an observation-only file.
        """
        if self.observation_only:
            raise DatasetError(f"{self.path} holds recorded logs (truth: none): it has no simulation config")
        return DataConfig.from_json(self.attrs["config"])

    @property
    def conservative(self) -> bool:
        """Whether it was made under the conservative protocol (free responses of a conservative variant)."""
        return False if self.observation_only else self.config.conservative

    @property
    def dt(self) -> float:
        """Interval between recorded samples (s)."""
        return float(self.attrs["record_dt"])

    @property
    def model_xml(self) -> str:
        return self._h5()["model_xml"][()].decode()

    def has(self, name: str) -> bool:
        return name in self._h5()

    def root(self, name: str) -> np.ndarray:
        """A root dataset such as ``paper_table`` or ``constraint_matrix``."""
        if name not in self._h5():
            raise DatasetError(f"{self.path} has no {name!r}")
        return self._h5()[name][()]

    def _split(self, split: str) -> h5py.Group:
        if split not in self.splits:
            raise DatasetError(f"{self.path} has no split {split!r}: it has {list(self.splits)}")
        return self._h5()[split]

    def trajectories(self, split: str) -> int:
        return int(self._split(split).attrs["trajectories"])

    def time(self, split: str) -> np.ndarray:
        return self._split(split)["time"][()]

    def describe(self, key: str) -> dict:
        """An array's ``units`` and, along its last axis, ``names`` (as stored, from any split)."""
        for split in self.splits:
            if key in self._split(split):
                return {k: _plain(v) for k, v in self._split(split)[key].attrs.items()}
        raise DatasetError(f"{self.path} has no array {key!r}")

    def describe_in(self, split: str, key: str) -> dict:
        """The attributes of one split's array, as stored."""
        g = self._split(split)
        if key not in g:
            raise DatasetError(f"{self.path} split {split!r} has no array {key!r}")
        return {k: _plain(v) for k, v in g[key].attrs.items()}

    def shape(self, split: str, key: str) -> tuple[int, ...]:
        """The stored shape of one split's array, read without its values."""
        g = self._split(split)
        if key not in g:
            raise DatasetError(f"{self.path} split {split!r} has no array {key!r}")
        return tuple(g[key].shape)

    def initial_state(self, split: str) -> np.ndarray:
        """(trajectories, nstate) ``mj_getState`` vectors the trajectories started from (layout: ``describe``).

        Raises:
            DatasetError: an observation-only file (no exact state is known).
        """
        self.refuse_truth(["initial_state"])
        return self._split(split)["initial_state"][()]

    def refuse_truth(self, keys: Sequence[str]) -> None:
        """Refuses, in one line, simulator truth asked of an observation-only file (``truth: none``).

        Raises:
            DatasetError: naming the arrays asked for that such a file cannot hold.
        """
        if not self.observation_only:
            return
        truth = [k for k in keys if k not in (*OBSERVED_ARRAYS, *PER_TRAJECTORY) or k == "initial_state"]
        if truth:
            raise DatasetError(f"{self.path} holds observations only (truth: none, recorded logs): it has no exact "
                               f"{', '.join(truth)}; train and judge it from the observed angles (--observations q)")

    def excitation(self, split: str) -> list[dict]:
        return [json.loads(s) for s in self._split(split)["excitation"].asstr()[()]]

    def provenance(self) -> dict[str, Any]:
        """Where data came from, as every file made from it records it (run.json, a checkpoint,
        results.json, a recording, an export): the file's path and sha256, its schema, its model
        and that model's hash, the record interval and when the file was made."""
        return {"path": str(self.path), "sha256": sha256(self.path), "schema_version": self.attrs["schema_version"],
                "model_name": self.attrs["model_name"], "model_sha256": self.attrs["model_sha256"], "dt": self.dt,
                "record_every": int(self.attrs["record_every"]), "integrator": self.attrs["integrator"],
                "created_utc": self.attrs["created_utc"]}

    def trained_on(self, read: Sequence[str], coords: Coordinates) -> TrainedOn:
        """``provenance`` as a run records it: with the arrays the run read and the coordinates it learned in."""
        return TrainedOn.from_dict({**self.provenance(), "coordinates": list(read),
                                    "coordinate_system": coords.to_dict()})

    def check_finite(self) -> None:
        """Refuses a file with NaN or Inf in any numeric array, naming where: every split's arrays,
        times and initial states, and the root arrays (``constraint_matrix``, ``paper_table``).

        A learner trains on some arrays and is judged on others (``q`` against its ``q_ind``), so the
        whole file is checked, not only what one run reads. Read a trajectory block at a time; a
        file already checked unchanged (same size and modification time) in this process is not
        read again.

        Raises:
            DatasetError: the split, array, trajectory and sample of the first non-finite value.
        """
        stat = self.path.stat()
        key = (str(self.path.resolve()), stat.st_size, stat.st_mtime_ns)
        if key in _FINITE_FILES:
            return
        f = self._h5()
        for name in ("constraint_matrix", "paper_table"):
            if name in f:
                _refuse_non_finite(self.path, name, f[name][()], first=0, per_trajectory=False)
        for split in self.splits:
            g = f[split]
            for name in (*self.arrays_in[split], "time", "initial_state"):
                if name not in g:
                    continue
                d = g[name]
                if d.ndim == 1:
                    _refuse_non_finite(self.path, f"{split}/{name}", d[()], first=0, per_trajectory=False)
                    continue
                block = max(1, (1 << 24) // max(1, d[0].nbytes))  # ~16 MB a read
                for lo in range(0, d.shape[0], block):
                    _refuse_non_finite(self.path, f"{split}/{name}", d[lo : lo + block], first=lo,
                                       per_trajectory=True)
        _FINITE_FILES.add(key)

    def read(self, split: str, keys: tuple[str, ...] | list[str] | None = None, *,
             trajectories: slice | np.ndarray | None = None, samples: slice | None = None, torch: bool = False,
             dtype=None) -> dict:
        """Arrays of one split, as numpy arrays or torch tensors.

        Args:
            split: ``train``, ``val``, ``test`` or ``test_ood``.
            keys: which arrays (default: all of them).
            trajectories: a slice or index array of trajectories (default: all).
            samples: a slice of each trajectory's samples (default: all); only these are read.
            torch: return ``torch.Tensor`` instead of ``np.ndarray``.
            dtype: numpy or torch dtype to cast to (default float64 as stored).
        """
        g = self._split(split)
        keys = tuple(keys) if keys is not None else self.arrays_in[split]
        self.refuse_truth(keys)
        missing = [k for k in keys if k not in g]
        if missing:
            have = list(self.arrays_in[split])
            raise DatasetError(f"{self.path} split {split!r} has no arrays {missing}: it has {have}")
        sel = slice(None) if trajectories is None else trajectories
        within = slice(None) if samples is None else samples
        if isinstance(sel, np.ndarray):
            order = np.argsort(sel)  # h5py fancy indexing needs increasing indices
            out = {k: g[k][np.sort(sel), within][np.argsort(order)] for k in keys}
        else:
            out = {k: g[k][sel, within] for k in keys}
        if torch:
            import torch as _torch

            return {k: _torch.as_tensor(v if dtype is None else v.astype(_np_dtype(dtype))) for k, v in out.items()}
        return out if dtype is None else {k: v.astype(dtype) for k, v in out.items()}


_FINITE_FILES: set[tuple[str, int, int]] = set()  # (path, size, mtime) of files found finite in this process


def _refuse_non_finite(path: Path, where: str, values: np.ndarray, *, first: int, per_trajectory: bool) -> None:
    bad = ~np.isfinite(values)
    if not bad.any():
        return
    at = np.argwhere(bad)[0]
    value = values[tuple(at)]
    if per_trajectory:
        place = f" at trajectory {first + int(at[0])}" + (f", sample {int(at[1])}" if len(at) > 1 else "")
    else:
        place = f" at index {tuple(int(i) for i in at)}"
    raise DatasetError(f"{path}: {where} holds {value}{place}: non-finite values cannot be trained on or judged; "
                       f"regenerate or repair the file (python -m pipeline check --data {path})")


def coordinates(ds: Dataset, choice: str = "auto") -> Coordinates:
    """The coordinate system ``choice`` resolves to in a dataset.

    Args:
        ds: the dataset.
        choice: ``independent``, ``full``, or ``auto``: independent where the model has joint
            equalities (the file holds the reduced arrays), else full.

    Raises:
        DatasetError: independent coordinates asked of a dataset without joint equalities.
    """
    if choice not in COORDINATES:
        raise ValueError(f"unknown coordinates {choice!r}: expected one of {COORDINATES}")
    have = ds.arrays_in[ds.splits[0]]
    reduced = (Q_OBS_IND if ds.observation_only else "p_ind") in have
    if choice == "independent" and not reduced:
        raise DatasetError(f"{ds.path} has no independent coordinates (no joint equality): use --coordinates full")
    system = "independent" if choice == "independent" or (choice == "auto" and reduced) else "full"
    joints = ds.attrs["independent_joints"] if system == "independent" else ds.attrs["joint_names"]
    return Coordinates(system=system, joints=tuple(joints))


def coordinate_keys(ds: Dataset, choice: str = "auto", state: str = "momentum") -> tuple[str, str, str, str]:
    """The arrays holding a learner's state (q, s) and its rate (q', s') in the coordinates ``choice``
    resolves to (``coordinates``), checked to be in the file.

    Raises:
        DatasetError: independent coordinates asked of a dataset without joint equalities, or a file
            without the accelerations a velocity state needs (made before they were stored).
    """
    keys = coordinates(ds, choice).keys(state)
    ds.refuse_truth(keys)
    if state == "velocity" and keys[3] not in ds.arrays_in[ds.splits[0]]:
        raise DatasetError(f"{ds.path} has no {keys[3]} (written before it was stored): regenerate it with "
                           f"python -m pipeline data")
    return keys


def _np_dtype(dtype):
    import torch as _torch

    if isinstance(dtype, _torch.dtype):
        return _torch.empty((), dtype=dtype).numpy().dtype
    return dtype


def _plain(value):
    if isinstance(value, np.ndarray):
        return [v.decode() if isinstance(v, bytes) else v.item() if hasattr(v, "item") else v for v in value]
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.generic):
        return value.item()
    return value


_DIGESTS: dict[tuple[str, int, int], str] = {}  # (path, size, mtime) -> sha256, for files read in this process


def sha256(path: Path) -> str:
    """Hex digest of a file's bytes (for provenance in checkpoints); a file unchanged since it was
    last hashed in this process (same size and modification time) is not read again."""
    import hashlib

    stat = Path(path).stat()
    key = (str(Path(path).resolve()), stat.st_size, stat.st_mtime_ns)
    if key in _DIGESTS:
        return _DIGESTS[key]
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    _DIGESTS[key] = h.hexdigest()
    return _DIGESTS[key]
