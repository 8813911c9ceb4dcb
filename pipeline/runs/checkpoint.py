"""A run folder's checkpoints: ``checkpoint.pt`` (what the run hands on: a learner's best weights, or a
fitted MJCF's text) and ``last.pt`` (everything a resume needs), both loaded weights-only.

A checkpoint is a plain dict of tensors and plain containers: ``train_config``, ``learner_config`` and
``dataset`` (as run.json records them) beside what the kind stores (``weights``, or ``xml``). The kind
that wrote it reads it back (``pipeline.kinds``); this module only says how a file is written and read,
and what every reader checks.
"""

from __future__ import annotations

import dataclasses
import pickle
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from pipeline.data import sensors
from pipeline.files import atomic_path
from pipeline.records.run import TrainedOn

CHECKPOINT = "checkpoint.pt"  # what the run hands on, for evaluation and replay
LAST = "last.pt"  # everything needed to resume
DTYPES = {"float32": torch.float32, "float64": torch.float64}


class CheckpointError(ValueError):
    """A checkpoint that cannot be loaded safely (one-line message naming the file)."""


def save_checkpoint(path: Path, payload: Mapping[str, Any]) -> None:
    """Writes a checkpoint atomically (tensors and plain containers only, so it loads weights-only)."""
    with atomic_path(Path(path)) as tmp:
        torch.save(dict(payload), tmp)


def load_checkpoint(path: Path) -> dict:
    """A checkpoint's payload, loaded with ``weights_only=True`` (tensors and plain containers only)."""
    if not Path(path).is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:  # weights_only refused it: nothing in it was executed
        raise CheckpointError(f"{path}: refused, it holds pickled objects beyond tensors and plain containers "
                              f"(this project's checkpoints load with torch.load(weights_only=True))") from err
    except (EOFError, RuntimeError) as err:  # truncated or not a torch file at all
        raise CheckpointError(f"{path}: not a readable checkpoint ({' '.join(str(err).split())[:120]})") from err


@dataclasses.dataclass(frozen=True)
class Checkpoint:
    """A checkpoint's payload by field: what every run stores (its configs and dataset) and what its kind adds.

    ``checkpoint.pt`` holds a learner's ``weights`` (and the epoch and best validation it was taken at) or a
    fitted MJCF's text (``xml``, with the ``prior_xml`` it was fitted from); ``last.pt`` adds a resume's state.
    """

    train_config: Mapping[str, Any]
    learner_config: Mapping[str, Any]
    dataset: Mapping[str, Any]
    weights: Mapping[str, torch.Tensor] | None = None
    epoch: int | None = None
    best: Mapping[str, Any] | None = None
    kind: str | None = None
    xml: str | None = None
    prior_xml: str | None = None
    optimizer: Mapping[str, Any] | None = None
    scheduler: Mapping[str, Any] | None = None
    generator: torch.Tensor | None = None
    history: list | None = None
    step: int | None = None
    finished: bool | None = None

    @property
    def trained_on(self) -> TrainedOn:
        return TrainedOn.from_dict(self.dataset)

    @property
    def n(self) -> int:
        return self.learner_config["n"]

    @property
    def m(self) -> int:
        return self.learner_config["m"]

    def payload(self) -> dict[str, Any]:
        """The plain dict ``save_checkpoint`` writes: the fields that are set."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if getattr(self, f.name) is not None}


def read_checkpoint(path: Path) -> Checkpoint:
    """A checkpoint file by field (``load_checkpoint``'s payload).

    Raises:
        CheckpointError: a payload that is not a checkpoint of this project's (unknown or missing fields).
    """
    payload = load_checkpoint(path)
    try:
        return Checkpoint(**payload)
    except TypeError as err:
        raise CheckpointError(f"{path}: not a checkpoint of this project's ({err})") from None


def check_dimensions(n: int, m: int, model_name: str, ds: Any, keys: tuple[str, ...]) -> None:
    """Raises a one-line error when a run of ``n`` coordinates and ``m`` controls (trained on ``model_name``)
    does not fit a dataset whose coordinates are read from ``keys[0]``."""
    key = keys[0]
    if ds.observation_only:  # recorded logs: the coordinates' width is their observations'
        key = {of: obs for obs, of in sensors.OBSERVATIONS.items()}[key]
    q_dim = ds.shape(ds.splits[0], key)[-1]
    m_ds = len(ds.attrs["actuator_names"])
    if (n, m) != (q_dim, m_ds):
        raise ValueError(f"checkpoint trained on {model_name} (n={n}, m={m}) does not fit {ds.path} "
                         f"({ds.attrs['model_name']}: n={q_dim}, m={m_ds})")
