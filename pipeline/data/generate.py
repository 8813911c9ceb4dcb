"""The data stage: plan, simulate and stream a whole dataset into one atomic HDF5 file.

``prepare`` turns a model and the user's choices into what is simulated (the model itself, or its
conservative variant under the conservative protocol) and its config; ``generate_file`` writes
it. The pieces are ``pipeline.sim.plan`` (what), ``pipeline.sim.simulate`` (how) and
``pipeline.data.writer`` (the file format).
"""

from __future__ import annotations

import contextlib
import datetime
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import h5py

from pipeline.data import schema
from pipeline.data.dataset import PER_TRAJECTORY, SCHEMA_VERSION, UPGRADABLE, DatasetError
from pipeline.data.writer import Header, Writer, check_output
from pipeline.files import atomic_path
from pipeline.sim import models, simulate
from pipeline.sim.models import Model, check_supported, conservative
from pipeline.sim.plan import DataConfig, Plan, conservative_config, plan

# What simulates a plan: (model, config, plan) -> (split, lo, hi, arrays) in plan order. In process by
# default; pipeline.execution.distributed.ray_chunks runs the same pieces as Ray tasks.
ChunkSource = Callable[[Model, DataConfig, Plan], Iterator[tuple[str, int, int, dict]]]


def prepare(model: Model, *, conservative_protocol: bool = False, **overrides: Any) -> tuple[Model, DataConfig]:
    """The model to simulate and its config.

    Args:
        model: the loaded model.
        conservative_protocol: simulate its conservative variant (no damping, equalities or limits)
            under free responses over about 100 of the variant's slowest periods
            (``plan.conservative_config``), computed from the model, whatever its name.
        overrides: ``DataConfig`` fields the user set.

    Raises:
        ValueError: invalid config values, or a conservative model without a natural period.
        ModelError: a free or ball joint.
    """
    check_supported(model.mj, model.name)
    if not conservative_protocol:
        return model, DataConfig(**overrides)
    variant = conservative(model)
    return variant, conservative_config(variant.mj, **overrides)


def generate_file(path: Path, model: Model, cfg: DataConfig, *, overwrite: bool = False,
                  progress: Callable[[int], None] | None = None,
                  chunks: ChunkSource = simulate.generate_chunks) -> Path:
    """Plans, simulates and writes a whole dataset, streaming each chunk to disk as it finishes.

    Args:
        path: the ``.h5`` file (checked before anything is simulated; replaced atomically).
        model: the model to simulate (``prepare``'s).
        cfg: its config.
        overwrite: replace an existing file.
        progress: called with the number of trajectories just written.
        chunks: what simulates the plan (``simulate.generate_chunks``, or the Ray backend's); it is
            closed on any exception, so that a backend can stop the work it has in flight.

    Raises:
        DatasetError: an output that exists without ``overwrite`` or cannot be written.
    """
    check_output(path, overwrite=overwrite)
    p = plan(model, cfg)
    table = simulate.paper_table(model, record_every=cfg.record_every) if model.mj.nv == 1 else None
    with Writer(path, Header.simulated(model, cfg, p, paper_table=table), overwrite=overwrite) as w, \
            contextlib.closing(chunks(model, cfg, p)) as stream:
        for split, lo, hi, arrays in stream:
            w.put(split, lo, hi, arrays)
            if progress is not None:
                progress(hi - lo)
    return w.path


def upgrade(path: Path, out: Path | None = None) -> Path:
    """Rewrites a schema-1 file as schema 2, every stored value kept: the arrays gain their ``units``
    and ``names``, each split its ``initial_state``.

    A schema-1 trajectory started from MuJoCo's reset state with its first recorded (q, q'), so the
    initial state is rebuilt exactly from them. Its ``model_xml`` stays as stored; schema 1 did not
    simulate that text itself, so a rollout from it matches the stored q to about 1e-7 rad, not bit
    for bit (the file's ``upgraded_from`` says so); regenerate the file where that matters.

    Args:
        path: the schema-1 ``.h5`` file.
        out: where to write (default: replace ``path``, atomically).

    Raises:
        DatasetError: a file that is not a schema-1 dataset, or an output that cannot be written.
    """
    path, out = Path(path), Path(out) if out is not None else Path(path)
    if not path.is_file():
        raise DatasetError(f"dataset not found: {path}")
    if out != path:
        check_output(out, overwrite=False)
    try:
        source = h5py.File(path, "r")
    except OSError as err:
        raise DatasetError(f"cannot read {path} as HDF5: {' '.join(str(err).split())}") from None
    with source, atomic_path(out) as tmp, h5py.File(tmp, "w") as f:
        version = source.attrs.get("schema_version")
        if version not in UPGRADABLE:
            raise DatasetError(f"{path} has schema_version {version}: only versions {list(UPGRADABLE)} upgrade to "
                               f"{SCHEMA_VERSION}")
        mj = models.from_xml(source["model_xml"][()].decode())
        for name in source:
            source.copy(source[name], f, name=name)
        f.attrs.update(dict(source.attrs))
        f.attrs.update(schema_version=SCHEMA_VERSION, upgraded_from=int(version),
                       upgraded_utc=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"))
        for split in f:
            g = f[split]
            if not isinstance(g, h5py.Group):
                continue
            for key in g:
                if key not in PER_TRAJECTORY or key == "time":
                    g[key].attrs.update(schema.describe(mj, key))
            q0, v0 = g["q"][:, 0], g["qdot"][:, 0]
            d = g.create_dataset("initial_state", data=simulate.initial_states(mj, q0, v0))
            d.attrs.update(schema.describe(mj, "initial_state"))
    return out
