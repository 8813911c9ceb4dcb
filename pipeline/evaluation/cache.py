"""Rollouts kept between evaluations, so that nothing is rolled out twice.

A benchmark's seed folders judge the same held-out starts: MuJoCo's floors are the same in every folder, and
a deterministic kind's one run (a fitted MJCF) stands in each of them. ``RolloutCache`` keeps every rollout
an evaluation makes, under a key of everything that determines it: the source (the floors, or a run's
checkpoint and run.json by content), the dataset's sha256, the coordinates, the judged start and its
estimator, the selected trajectories, the horizon and the device. A folder that asks for the same rollout
reads it back, bit for bit the arrays it would have computed; one that differs in any of those asks anew.

The cache holds results of the code that wrote them: a folder of a benchmark run with other code should be
removed with the runs it judged (``make clean``'s ``benchmark/``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from pipeline.data.dataset import sha256
from pipeline.files import atomic_path
from pipeline.records.run import RUN_JSON
from pipeline.runs import estimate
from pipeline.runs.checkpoint import CHECKPOINT
from pipeline.runs.folder import Run, RunsFolder
from pipeline.runs.kind import Prediction
from pipeline.sim import floors

ROLLOUTS_DIR = "rollouts"  # a benchmark dataset folder's cache, beside its seed folders
CACHE_FORMAT = 1  # raised when what a key covers or what an entry holds changes
FLOORS = "floors"  # the source name of MuJoCo's floors


def run_source(run: Run) -> str:
    """A run's identity by content: its kind, checkpoint and run.json (a copied run is the same source)."""
    return f"{run.kind}:{sha256(run.path / CHECKPOINT)}:{sha256(run.path / RUN_JSON)}"


def rollout_key(folder: RunsFolder, source: str, selection: Mapping[str, np.ndarray], steps: int) -> str:
    """The sha256 of everything that determines one source's rollouts of ``selection`` over ``steps`` records."""
    payload = {
        "format": CACHE_FORMAT, "source": source, "dataset": folder.runs[0].record.dataset.sha256,
        "coordinates": folder.coordinates.to_dict(), "observed": folder.observed,
        "start_record": folder.start_record, "device": folder.device,
        "estimator": {"prefix_s": estimate.PREFIX_S, "eps": estimate.EPS, "iterations": estimate.ITERATIONS,
                      "ftol": estimate.FTOL, "xtol": estimate.XTOL, "perturbation": floors.PERTURBATION},
        "selection": {split: [int(i) for i in idx] for split, idx in selection.items()}, "steps": int(steps),
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


SEP = "|"  # between a split's, a source's and an array's names in an entry
TOOK = "took_s"  # an entry's array of the seconds its rollouts took


@dataclasses.dataclass(frozen=True)
class RolloutCache:
    """A folder of rollouts, one ``<key>.npz`` each, written atomically (a reader never sees half an entry)."""

    root: Path

    def _path(self, key: str) -> Path:
        return Path(self.root) / f"{key}.npz"

    def _read(self, key: str) -> dict[str, np.ndarray] | None:
        path = self._path(key)
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as z:
                return {name: z[name] for name in z.files}
        except (OSError, ValueError, EOFError):  # an unreadable entry is computed again and replaced
            return None

    def _write(self, key: str, arrays: Mapping[str, np.ndarray]) -> None:
        Path(self.root).mkdir(parents=True, exist_ok=True)
        with atomic_path(self._path(key)) as tmp, open(tmp, "wb") as f:
            np.savez(f, **arrays)

    def predictions(self, key: str) -> dict[str, Prediction] | None:
        """A model's rollouts kept under ``key``, {split: Prediction}, or None."""
        z = self._read(key)
        if z is None:
            return None
        splits = dict.fromkeys(name.split(SEP)[0] for name in z)
        return {s: Prediction(q=z[f"{s}{SEP}q"], p=z[f"{s}{SEP}p"], energy=z.get(f"{s}{SEP}energy"),
                              seconds=float(z[f"{s}{SEP}{TOOK}"])) for s in splits}

    def keep_predictions(self, key: str, by_split: Mapping[str, Prediction]) -> None:
        arrays: dict[str, np.ndarray] = {}
        for s, pr in by_split.items():
            arrays |= {f"{s}{SEP}q": pr.q, f"{s}{SEP}p": pr.p, f"{s}{SEP}{TOOK}": np.float64(pr.seconds)}
            if pr.energy is not None:
                arrays[f"{s}{SEP}energy"] = pr.energy
        self._write(key, arrays)

    def floors(self, key: str) -> tuple[dict[str, dict[str, tuple[np.ndarray, np.ndarray]]], float] | None:
        """MuJoCo's floors kept under ``key`` ({split: {floor name: (q, p)}}, the seconds they took), or None."""
        z = self._read(key)
        if z is None:
            return None
        out: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {}
        for name in z:
            if name.endswith(f"{SEP}q"):
                split, floor, _ = name.split(SEP)
                out.setdefault(split, {})[floor] = (z[name], z[f"{split}{SEP}{floor}{SEP}p"])
        return out, float(z[TOOK])

    def keep_floors(self, key: str, by_split: Mapping[str, Mapping[str, tuple[np.ndarray, np.ndarray]]],
                    seconds: float) -> None:
        arrays: dict[str, np.ndarray] = {TOOK: np.float64(seconds)}
        for split, rolled in by_split.items():
            for floor, (q, p) in rolled.items():
                arrays |= {f"{split}{SEP}{floor}{SEP}q": q, f"{split}{SEP}{floor}{SEP}p": p}
        self._write(key, arrays)
