"""A run folder's files: the checkpoint format, the run record, loading a trained learner.

A run folder (``runs/<dataset>/<learner>/``) holds ``checkpoint.pt`` (the best weights, with the
full learner and training config and the dataset's provenance), ``last.pt`` (everything a resume
needs) and ``run.json`` (config, provenance, history, final metrics), written last. Training writes
them through this module; evaluation and replay read them through it (``pipeline.training.runs``),
and need nothing of the training loop.
"""

from __future__ import annotations

import json
import pickle
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch

from pipeline import learners
from pipeline.data.dataset import Dataset
from pipeline.files import atomic_path, atomic_write_text

CHECKPOINT = "checkpoint.pt"  # best weights, for evaluation and replay
LAST = "last.pt"  # everything needed to resume
RUN_JSON = "run.json"  # config, provenance, history, metrics
DTYPES = {"float32": torch.float32, "float64": torch.float64}


class CheckpointError(ValueError):
    """A checkpoint that cannot be loaded safely (one-line message naming the file)."""


def upgrade_train_config(raw: Mapping[str, Any]) -> dict[str, Any]:
    """A stored ``train_config`` in the current form.

    Older runs stored the physical model as ``kind: structured`` with ``physical: true``; it is
    the kind ``physical`` now.
    """
    out = dict(raw)
    if out.pop("physical", False):
        out["kind"] = "physical"
    for option in ("quadratic_init", "separable", "constant_force"):  # off in every run written before they existed
        out.setdefault(option, False)
    out.setdefault("init", "random")
    out.setdefault("hold", [])
    out.setdefault("observations", "exact")
    out.setdefault("prior", None)
    return out


def upgrade_learner_config(raw: Mapping[str, Any], kind: str) -> dict[str, Any]:
    """A stored ``learner_config`` in the current form: a structured checkpoint written before its Cholesky
    diagonal's map was recorded used the softplus, and keeps it."""
    out = dict(raw)
    if kind == "structured":
        out.setdefault("cholesky_diagonal", "softplus")
    return out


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


def write_record(run_dir: Path, record: Mapping[str, Any]) -> None:
    """Writes ``run.json`` atomically; it is written last, so its presence means the run finished."""
    atomic_write_text(Path(run_dir) / RUN_JSON, json.dumps(record, indent=1))


def load_learner(run_dir: Path, *, device: str = "cpu",
                 dtype: torch.dtype | None = None) -> tuple[learners.Learner, dict]:
    """The best model of a run folder and its checkpoint payload.

    Args:
        run_dir: the run folder.
        device: where to build the model.
        dtype: its dtype; ``None`` keeps the one it was trained in.
    """
    payload = load_checkpoint(Path(run_dir) / CHECKPOINT)
    tcfg = upgrade_train_config(payload["train_config"])
    lcfg = learners.LearnerConfig.from_dict(upgrade_learner_config(payload["learner_config"], tcfg["kind"]))
    model = learners.build(tcfg["kind"], lcfg, dtype=dtype or DTYPES[tcfg["dtype"]], device=device)
    model.load_state_dict(payload["weights"])
    return model, payload


def check_compatible(payload: Mapping[str, Any], ds: Dataset, keys: Sequence[str]) -> None:
    """Raises a one-line error when a checkpoint does not fit a dataset's dimensions."""
    lcfg = payload["learner_config"]
    q_dim = ds.read(ds.splits[0], [keys[0]], trajectories=slice(0, 1))[keys[0]].shape[-1]
    m = len(ds.attrs["actuator_names"])
    if (lcfg["n"], lcfg["m"]) != (q_dim, m):
        raise ValueError(
            f"checkpoint trained on {payload['dataset']['model_name']} (n={lcfg['n']}, m={lcfg['m']}) does not fit "
            f"{ds.path} ({ds.attrs['model_name']}: n={q_dim}, m={m})"
        )
