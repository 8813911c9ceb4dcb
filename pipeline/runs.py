"""Run folders: the checkpoint format, loading a trained learner, finding runs and their dataset.

A run folder (``runs/<dataset>/<learner>/``) holds ``checkpoint.pt`` (the best weights, with the
full learner and training config and the dataset's provenance), ``last.pt`` (everything a resume
needs) and ``run.json`` (config, provenance, history, final metrics), written last. Training writes
them through this module; evaluation and replay read them through it, and need nothing of the
training loop.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import pickle
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch

from pipeline import learners
from pipeline.dataset import Dataset, sha256
from pipeline.files import atomic_path, atomic_write_text

CHECKPOINT = "checkpoint.pt"  # best weights, for evaluation and replay
LAST = "last.pt"  # everything needed to resume
RUN_JSON = "run.json"  # config, provenance, history, metrics
DTYPES = {"float32": torch.float32, "float64": torch.float64}


# ----------------------------------------------------------------------------- checkpoint format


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
    lcfg = learners.LearnerConfig.from_dict(payload["learner_config"])
    tcfg = upgrade_train_config(payload["train_config"])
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


# ----------------------------------------------------------------------------- run folders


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
        """``plain``, ``hamiltonian`` or ``physical``: the learner class's own metadata."""
        return learners.LEARNERS[self.kind].family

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
        ValueError: runs of different datasets or coordinates, a missing dataset file, or a file
            whose sha256 differs from the one trained on.
    """
    by_sha: dict[str, list[Run]] = collections.defaultdict(list)
    for run in runs:
        by_sha[run.record["dataset"]["sha256"]].append(run)
    if len(by_sha) > 1:
        groups = "; ".join(f"{', '.join(r.name for r in rs)}: {rs[0].record['dataset']['path']} (sha256 {sha[:12]})"
                           for sha, rs in by_sha.items())
        raise ValueError(f"runs in {runs_dir} were trained on different datasets ({groups}): "
                         f"evaluate each dataset's runs in its own folder or pass --models")
    coords = {r.record["dataset"]["coordinates"][0] for r in runs}  # each run's state may differ, not its q
    if len(coords) > 1:
        raise ValueError(f"runs in {runs_dir} use different coordinates {sorted(coords)}: "
                         f"their errors are not comparable")
    provenance = runs[0].record["dataset"]
    recorded = Path(provenance["path"])
    # A relative path was relative to where training ran: try here, then every folder above the runs.
    above = [] if recorded.is_absolute() else [d / recorded for d in Path(runs_dir).resolve().parents]
    candidates = [recorded, *above]
    path = next((c for c in candidates if c.is_file()), None)
    if path is None:
        raise ValueError(f"dataset {recorded} of the runs in {runs_dir} not found")
    digest = sha256(path)
    if digest != provenance["sha256"]:
        raise ValueError(f"dataset {path} changed since training: sha256 {digest[:12]}, runs trained on "
                         f"{provenance['sha256'][:12]}")
    return path, provenance
