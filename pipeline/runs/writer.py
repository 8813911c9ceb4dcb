"""A run folder's one writer, for every kind: the folder made ready (a fresh run's leftovers removed), checkpoints,
the training curves and each epoch's progress, the kind's own files, and run.json written last.

``run.json`` is written last and atomically, so that its presence means the run finished (or failed as a run, and
says why); everything a finished run leaves (``checkpoint.pt``, ``last.pt``, the curves, a kind's own files) is
removed before a fresh run writes anything, so that nothing of an earlier run outlives it.

A run's key (``run_key``) is the sha256 of what determines it: its kind, the dataset's sha256, its options as
resolved (the seed among them) and the code that trains it (``code_version``: not the evaluation's, the replay's,
the benchmarks' or the command line's). run.json records it, so that a
benchmark that needs the same run again finds it finished, and one that finds another key trains again.
"""

from __future__ import annotations

import functools
import hashlib
import json
import shutil
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from pipeline.files import atomic_write_text
from pipeline.records.run import RUN_JSON, Epoch, Machine, RunRecord, read_run
from pipeline.runs.checkpoint import CHECKPOINT, LAST, save_checkpoint
from pipeline.runs.curves import CURVES, Curves

PACKAGE = Path(__file__).resolve().parent.parent
# The code a run's training can execute: the stages up to the kinds (tests/test_layers.py's order) and the shipped
# models. The evaluation, the replay, the benchmarks and the command line read runs or hand them options (which the
# key holds) without changing how one trains, so that an edit there retrains nothing.
TRAINING_CODE = ("__init__.py", "codepaths.py", "files.py", "options.py", "records", "sim", "execution", "data",
                 "learners", "runs", "training", "kinds")


@functools.cache
def code_version() -> str:
    """The sha256 of the code a run's training executes (``TRAINING_CODE``: every ``.py`` and ``.xml`` under it, by
    path)."""
    h = hashlib.sha256()
    files = (p for part in TRAINING_CODE for p in ([PACKAGE / part] if part.endswith(".py") else
                                                    (PACKAGE / part).rglob("*")))
    for path in sorted(p for p in files if p.suffix in (".py", ".xml") and "__pycache__" not in p.parts):
        h.update(str(path.relative_to(PACKAGE)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def run_key(kind: str, data_sha256: str, options: Mapping[str, Any]) -> str:
    """The sha256 of a run's kind, dataset, resolved options (its seed among them) and code."""
    payload = {"kind": kind, "data": data_sha256, "options": options, "code": code_version()}
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()


def finished(out: Path, key: str) -> RunRecord | None:
    """The record of the run in ``out`` when it finished with this key; None where there is none, or another."""
    if not (Path(out) / RUN_JSON).is_file():
        return None
    record = read_run(out)
    return record if record.key == key else None


class RunWriter:
    """Writes one run folder.

    Args:
        out: the run folder (created).
        key: the run's key (``run_key``), recorded in run.json.
        files: the kind's own files in the folder (``fitted.xml``), removed with the rest before a fresh run.
        curves: also write the training curves as TensorBoard events (``CURVES``).
        progress: called with every epoch's (or step's) record.
    """

    def __init__(self, out: Path, key: str, *, files: Sequence[str] = (), curves: bool = False,
                 progress: Callable[[Epoch], None] | None = None):
        self.out, self.key, self.files = Path(out), key, tuple(files)
        self._curves_asked, self._progress = curves, progress
        self._curves: Curves | None = None

    def begin(self, *, resume: bool = False, first_epoch: int = 0) -> None:
        """Makes the folder ready: a fresh run removes everything an earlier run left; a resumed one keeps it (its
        curves from ``first_epoch`` on are superseded)."""
        self.out.mkdir(parents=True, exist_ok=True)
        if not resume:
            for name in (RUN_JSON, CHECKPOINT, LAST, *self.files):
                (self.out / name).unlink(missing_ok=True)
            shutil.rmtree(self.out / CURVES, ignore_errors=True)
        if self._curves_asked:
            self._curves = Curves(self.out / CURVES, first_epoch=first_epoch)

    def checkpoint(self, payload: Mapping[str, Any]) -> None:
        """``checkpoint.pt``: what the run hands on (its best weights, a fit)."""
        save_checkpoint(self.out / CHECKPOINT, payload)

    def last(self, payload: Mapping[str, Any]) -> None:
        """``last.pt``: everything a resume needs."""
        save_checkpoint(self.out / LAST, payload)

    def file(self, name: str, text: str) -> Path:
        """One of the kind's own files, atomically."""
        atomic_write_text(self.out / name, text)
        return self.out / name

    def epoch(self, record: Mapping[str, Any] | Epoch) -> None:
        """An epoch's (or step's) record: into the curves and to the progress callback."""
        epoch = record if isinstance(record, Epoch) else Epoch.from_dict(record)
        if self._curves is not None:
            self._curves.add(epoch)
        if self._progress is not None:
            self._progress(epoch)

    def close(self) -> None:
        if self._curves is not None:
            self._curves.close()
            self._curves = None

    def finish(self, **fields: Any) -> RunRecord:
        """Writes run.json, last, from the kind's fields with what every run records beside them: the key, the code
        paths and the machine, and the versions of torch and MuJoCo."""
        import mujoco
        import torch

        from pipeline.codepaths import code_paths

        self.close()
        record = RunRecord(**{"code_paths": code_paths(), "machine": Machine.here(), "torch": torch.__version__,
                              "mujoco": mujoco.__version__, "key": self.key, **fields})
        record.write(self.out)
        return record
