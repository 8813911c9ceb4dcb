"""Every kind of model, each one file that implements ``pipeline.runs.kind.Kind``, joined here into the one
registry the stages read: the torch learners (``learned``), the fitted MJCF (``sysid``) and the residual on
MuJoCo's step (``residual``).

A new kind is a file beside these and one entry below; nothing else branches on a kind's name.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from pipeline.kinds import learned, residual, sysid
from pipeline.runs.folder import RunsFolder
from pipeline.runs.kind import Registry

REGISTRY = Registry([*learned.LEARNED, sysid.Sysid(), residual.Residual()])


def open_runs(path: Path, *, models: Sequence[str] | None = None, device: str = "cpu") -> RunsFolder:
    """A folder of runs, each loaded through its kind (``RunsFolder`` with ``REGISTRY``)."""
    return RunsFolder(path, REGISTRY, models=models, device=device)
