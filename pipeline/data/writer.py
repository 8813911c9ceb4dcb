"""The one writer of a dataset file: a header that says what the file is, then its arrays streamed in.

Every file is written here, whether simulated (``pipeline.data.generate``) or imported from a real finger's logs
(``pipeline.data.importer``), so the layout of docs/data.md has one writer. What differs between the two is a
``Header``: the model's text and name, the config, the record interval, each split's size, records and
excitations, and for an import the ``truth`` and ``provenance`` attributes. The rest is the same for every file:
the root attributes, ``model_xml`` and ``model_sha256`` (always the sha256 of the ``model_xml`` text as stored,
UTF-8), ``record_dt`` (``timestep x record_every``), ``constraint_matrix``, and per split ``time`` and
``excitation``; and every per-sample array, created on its first ``put``: float64, one trajectory a chunk,
gzip-compressed with the shuffle filter, with its ``units`` and ``names`` (``pipeline.data.schema``) and the
further attributes the header gives it (an observation's noise model).
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import functools
import hashlib
import json
import os
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import h5py
import mujoco
import numpy as np

from pipeline.data import schema, sensors
from pipeline.data.schema import SCHEMA_VERSION, DatasetError
from pipeline.files import atomic_path
from pipeline.sim import constraints
from pipeline.sim.models import Model, actuator_names, joint_names
from pipeline.sim.plan import SPLITS, DataConfig, Plan


def check_output(path: Path, *, overwrite: bool) -> Path:
    """Validates an output path before any work is done.

    Raises:
        DatasetError: an existing file without ``overwrite``, a missing or unwritable folder.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise DatasetError(f"{path} exists: pass --overwrite to replace it")
    if path.is_dir():
        raise DatasetError(f"{path} is a directory, expected a file path")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise DatasetError(f"cannot write {path}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise DatasetError(f"cannot write {path}: folder {parent} is not writable")
    return path


def text_sha256(text: str) -> str:
    """The sha256 of a text as a file stores it (UTF-8): ``model_sha256`` of a ``model_xml``."""
    return hashlib.sha256(text.encode()).hexdigest()


def _versions() -> dict[str, str]:
    import pipeline

    return {"pipeline": pipeline.__version__, "mujoco": mujoco.__version__, "numpy": np.__version__,
            "h5py": h5py.__version__, "python": sys.version.split()[0]}


# What a piece of trajectories adds before it is written: (split, first trajectory, arrays) -> further arrays.
Observe = Callable[[str, int, Mapping[str, np.ndarray]], Mapping[str, np.ndarray]]


@dataclasses.dataclass(frozen=True)
class Header:
    """What a file says of itself besides its per-sample arrays: all that differs between a simulated file and an
    imported one.

    Attributes:
        model_name: the ``model_name`` attribute.
        model_xml: the MJCF text stored as ``model_xml``; ``model_sha256`` is its ``text_sha256``.
        mj: the model compiled: its timestep, integrator, joint and actuator names, units and joint equalities.
        record_every: MuJoCo steps per record; ``record_dt`` and the times are ``timestep x record_every``.
        seed: the ``seed`` attribute.
        config: the ``config`` attribute, JSON (a ``DataConfig``, or an import's config).
        excitation: per split, one dict per trajectory (each stored as JSON): a split's size; a split that is not
            here has no group.
        records: per split, the samples of each of its trajectories.
        truth: the ``truth`` attribute, or None to leave it out (a simulated file).
        provenance: the ``provenance`` attribute (stored as JSON), or None to leave it out.
        paper_table: the (750, 4) table of a single-joint model, or None.
        attributes: further attributes of the arrays named here (an observation's noise model).
        observe: what each ``put`` adds to its arrays (a simulated file's sensors), or None.
    """

    model_name: str
    model_xml: str
    mj: mujoco.MjModel
    record_every: int
    seed: int
    config: str
    excitation: Mapping[str, Sequence[Mapping[str, Any]]]
    records: Mapping[str, int]
    truth: str | None = None
    provenance: Mapping[str, Any] | None = None
    paper_table: np.ndarray | None = None
    attributes: Mapping[str, Mapping[str, Any]] = dataclasses.field(default_factory=dict)
    observe: Observe | None = None

    @classmethod
    def simulated(cls, model: Model, cfg: DataConfig, plan: Plan, *, paper_table: np.ndarray | None = None
                  ) -> Header:
        """A simulated file's header: the model as simulated, its config and plan, and the sensors the config asks
        for (``pipeline.data.sensors``), which each ``put`` adds to the exact arrays."""
        observe, attributes = None, {}
        if sensors.observed(cfg):
            red = constraints.reduction(model.mj)
            independent = None if red.is_trivial else model.mj.jnt_qposadr[red.independent]
            observe = functools.partial(sensors.observe, cfg, independent=independent)
            attributes = {key: sensors.describe(cfg, key) for key in sensors.OBSERVATIONS}
        present = [s for s in SPLITS if len(plan.qpos0[s])]
        return cls(model_name=model.name, model_xml=model.xml, mj=model.mj, record_every=cfg.record_every,
                   seed=cfg.seed, config=cfg.to_json(), excitation={s: plan.excitation[s] for s in present},
                   records={s: plan.ctrl[s].shape[1] for s in present}, paper_table=paper_table,
                   attributes=attributes, observe=observe)


class Writer:
    """Streams a dataset into a temporary file beside ``path``, renamed into place on success.

    Use as a context manager and ``put`` pieces of trajectories as they come; an exception inside the block leaves
    no partial file and any existing ``path`` untouched.

    Raises:
        DatasetError: an output that exists without ``overwrite`` or cannot be written (``check_output``).
    """

    def __init__(self, path: Path, header: Header, *, overwrite: bool = False):
        self.path = check_output(path, overwrite=overwrite)
        self.header = header
        self._stack = contextlib.ExitStack()
        self._f: h5py.File | None = None
        self._red = constraints.reduction(header.mj)

    def __enter__(self) -> Writer:
        with contextlib.ExitStack() as stack:
            tmp = stack.enter_context(atomic_path(self.path))
            self._f = stack.enter_context(h5py.File(tmp, "w"))
            self._root()
            self._splits()
            self._stack = stack.pop_all()
        return self

    def __exit__(self, *exc) -> bool | None:
        return self._stack.__exit__(*exc)

    @property
    def dt(self) -> float:
        """The record interval (s)."""
        return self.header.mj.opt.timestep * self.header.record_every

    def _root(self) -> None:
        f, h, mj = self._f, self.header, self.header.mj
        jnames = joint_names(mj)
        f.attrs["schema_version"] = SCHEMA_VERSION
        if h.truth is not None:
            f.attrs["truth"] = h.truth
        f.attrs.update(
            model_name=h.model_name,
            model_sha256=text_sha256(h.model_xml),
            mujoco_version=mujoco.__version__,
            timestep=mj.opt.timestep,
            record_every=h.record_every,
            record_dt=self.dt,
            integrator=mujoco.mjtIntegrator(mj.opt.integrator).name.removeprefix("mjINT_"),
            seed=h.seed,
            config=h.config,
            joint_names=jnames,
            actuator_names=actuator_names(mj),
            independent_joints=[jnames[j] for j in self._red.independent],
            versions=json.dumps(_versions(), sort_keys=True),
            created_utc=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        )
        if h.provenance is not None:
            f.attrs["provenance"] = json.dumps(h.provenance, sort_keys=True)
        f.create_dataset("model_xml", data=h.model_xml, dtype=h5py.string_dtype())
        if h.paper_table is not None:
            d = f.create_dataset("paper_table", data=h.paper_table)
            d.attrs["columns"] = ["q", "p", "qdot", "pdot"]
            d.attrs["units"] = [schema.describe(mj, k)["units"][0] for k in ("q", "p", "qdot", "pdot")]
            d.attrs["dt"] = self.dt
        if not self._red.is_trivial:
            d = f.create_dataset("constraint_matrix", data=constraints.linear_matrix(mj, self._red))
            d.attrs["rows"] = schema.describe(mj, "q")["names"]
            d.attrs["columns"] = schema.describe(mj, "q_ind", self._red)["names"]

    def _splits(self) -> None:
        h = self.header
        for split in SPLITS:
            if split not in h.excitation:
                continue
            g = self._f.create_group(split)
            g.create_dataset("time", data=self.dt * np.arange(h.records[split])).attrs.update(
                schema.describe(h.mj, "time"))
            excitation = [json.dumps(e, sort_keys=True) for e in h.excitation[split]]
            g.create_dataset("excitation", data=excitation, dtype=h5py.string_dtype())
            g.attrs["trajectories"] = len(excitation)

    def put(self, split: str, lo: int, hi: int, arrays: Mapping[str, np.ndarray]) -> None:
        """Writes trajectories lo..hi-1 of ``split``, each array (hi - lo, ...); datasets are created on first use."""
        g = self._f[split]
        n = int(g.attrs["trajectories"])
        if self.header.observe is not None:
            arrays = {**arrays, **self.header.observe(split, lo, arrays)}
        for key, arr in arrays.items():
            if key not in g:
                shape = (n, *arr.shape[1:])
                d = g.create_dataset(key, shape=shape, dtype=np.float64, chunks=(1, *arr.shape[1:]),  # one per chunk
                                     compression="gzip", compression_opts=1, shuffle=True)
                d.attrs.update(schema.describe(self.header.mj, key, self._red))
                d.attrs.update(self.header.attributes.get(key, {}))
            g[key][lo:hi] = arr


def write(
    path: Path,
    model: Model,
    cfg: DataConfig,
    splits: Mapping[str, Mapping[str, np.ndarray]],
    plan: Plan,
    *,
    overwrite: bool = False,
    paper_table: np.ndarray | None = None,
) -> Path:
    """Writes in-memory simulated splits atomically (see ``Writer``).

    Args:
        path: the ``.h5`` file to write.
        model: the model the data came from (its MJCF text and hash are stored).
        cfg: the generation config (stored as JSON).
        splits: {split: arrays} from ``pipeline.sim.simulate.generate``.
        plan: the plan that produced them (excitation parameters are stored).
        overwrite: replace an existing file.
        paper_table: optional (750, 4) table for single-joint models.
    """
    with Writer(path, Header.simulated(model, cfg, plan, paper_table=paper_table), overwrite=overwrite) as w:
        for split, arrays in splits.items():
            w.put(split, 0, len(arrays["q"]), arrays)
    return w.path
