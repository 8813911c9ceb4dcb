"""The data stage: plan, simulate and stream a whole dataset into one atomic HDF5 file.

``prepare`` turns a model and the user's choices into what is simulated (the model itself, or its
conservative variant under the conservative protocol) and its config; ``generate_file`` writes
it. The pieces are ``pipeline.plan`` (what), ``pipeline.simulate`` (how) and
``pipeline.dataset`` (the file format).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from pipeline import simulate
from pipeline.dataset import Writer, check_output
from pipeline.models import Model, check_supported, conservative
from pipeline.plan import DataConfig, Plan, conservative_config, plan

# What simulates a plan: (model, config, plan) -> (split, lo, hi, arrays) in plan order. In process by
# default; pipeline.distributed.ray_chunks runs the same pieces as Ray tasks.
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
    with Writer(path, model, cfg, p, overwrite=overwrite, paper_table=table) as w, \
            contextlib.closing(chunks(model, cfg, p)) as stream:
        for split, lo, hi, arrays in stream:
            w.put(split, lo, hi, arrays)
            if progress is not None:
                progress(hi - lo)
    return w.path
