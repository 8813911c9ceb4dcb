"""The MJCF a run fits or steps, resolved once: what was given (an MJCF file, a MuJoCo-backed run folder's fit, or
nothing: the dataset's own model), its text and sha256, checked against the dataset's model and compiled.

A kind that takes a prior (``Kind.takes_prior``) is handed a ``Prior``, not a path: the text is read, checked and
compiled here, once, and every later stage of the run (the fit, the validation, the checkpoint, run.json) uses
this one object.
"""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import mujoco

from pipeline.records.run import PriorSource
from pipeline.runs.checkpoint import CHECKPOINT, read_checkpoint
from pipeline.sim import priors
from pipeline.sim.models import from_xml

DATASET, FILE, RUN = "dataset", "file", "run"  # where a prior's text came from, as run.json records it


@dataclasses.dataclass(frozen=True, eq=False)
class Prior:
    """A run's prior MJCF.

    Attributes:
        path: what was given (an MJCF file or a run folder), None for the dataset's own model.
        source: ``dataset``, ``file`` or ``run``.
        xml: its MJCF text, as written (a fit's, as the fit wrote it).
        sha256: of ``xml``.
        mj: ``xml`` compiled, energies on (``sim.models.from_xml``).
    """

    path: str | None
    source: str
    xml: str
    sha256: str
    mj: mujoco.MjModel

    @property
    def where(self) -> str:
        """How messages name it."""
        return f"--prior {self.path}" if self.path is not None else "the dataset's own model"

    def record(self) -> PriorSource:
        """What run.json records of it."""
        return PriorSource(path=self.path, source=self.source, sha256=self.sha256)


def mjcf_text(prior: str | Path) -> tuple[str, str]:
    """(source, MJCF text) of what a prior names: a run folder whose checkpoint holds an MJCF (a fitted one), or an
    MJCF file.

    Raises:
        ValueError: no such file or folder, or a run folder whose checkpoint holds no MJCF (one line each).
    """
    path = Path(prior)
    if path.is_dir():
        if not (path / CHECKPOINT).is_file():
            raise ValueError(f"--prior {path}: a folder with no checkpoint (a MuJoCo-backed run folder, such as a "
                             f"sysid fit, holds its MJCF in one)")
        xml = read_checkpoint(path / CHECKPOINT).xml
        if xml is None:
            raise ValueError(f"--prior {path}: the run of a kind that is not MuJoCo-backed: its checkpoint holds no "
                             f"MJCF (a sysid run folder holds its fit)")
        return RUN, xml
    if path.is_file():
        return FILE, path.read_text()
    raise ValueError(f"--prior {path}: no such MJCF file or sysid run folder")


def from_text(xml: str, *, path: str | None = None, source: str = FILE) -> Prior:
    """A prior from its MJCF text, compiled.

    Raises:
        ValueError: text that does not compile (one line).
    """
    where = f"--prior {path}" if path is not None else "the prior"
    try:
        mj = from_xml(xml)
    except ValueError as err:
        raise ValueError(f"{where}: not a loadable MJCF ({' '.join(str(err).split())[:120]})") from err
    return Prior(path=path, source=source, xml=xml, sha256=hashlib.sha256(xml.encode()).hexdigest(), mj=mj)


def resolve(given: str | Path | None, model_xml: str, *, data: str) -> Prior:
    """The prior ``given`` names, or the dataset's own model (``model_xml``) without one, checked to compile and
    to have the dataset model's joints, tendons and actuators.

    Raises:
        ValueError: a prior that cannot be read, does not compile, or does not fit the dataset (one line each).
    """
    if given is None:
        return from_text(model_xml, source=DATASET)
    source, xml = mjcf_text(given)
    prior = from_text(xml, path=str(given), source=source)
    different = priors.mismatch(prior.mj, from_xml(model_xml))
    if different:
        raise ValueError(f"--prior {given} does not fit {data}: {different}")
    return prior
