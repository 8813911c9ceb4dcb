"""Folders of runs: finding the runs of a folder and the one dataset they were trained on."""

from __future__ import annotations

import collections
import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pipeline import learners
from pipeline.data.dataset import sha256
from pipeline.training.checkpoint import CHECKPOINT, RUN_JSON, upgrade_train_config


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
