"""A dataset's observations as a real finger's logger would write them: the truth stripped, the angles in the
logger's units, a timestamp column with the logger's jitter. What ``pipeline import`` reads back.

Only ``q_obs`` (every joint) and ``ctrl_obs`` (every actuator) leave the file, each column named as its joint or
actuator is in the MJCF: nothing the simulator alone knows (q, q', p, energies, initial states, excitations). A
table (CSV, Parquet) is one continuous log: the trajectories one after another, split after split, each
``gap`` s after the last, so that the importer's gap rule finds them again. A LeRobot folder keeps each
trajectory as an episode (``pipeline.data.export`` writes it, with ``observation.state`` and ``action`` named
and in these units). Each stamp is moved by a uniform draw within +/- ``jitter`` s (seeded), the way a logger's
clock stamps samples taken on the simulator's grid; with no jitter the stamps are the grid's own.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from pipeline.data.dataset import Dataset, DatasetError
from pipeline.data.schema import CTRL_OBS, Q_OBS
from pipeline.files import atomic_path
from pipeline.options import option

TABLE_FORMATS = ("csv", "parquet")
UNITS = {"rad": 1.0, "deg": 180.0 / math.pi}  # a logger's angle unit, per rad
TIME_COLUMN = "timestamp"
_STREAM = 0x106  # keeps the jitter's stream apart from any other use of the seed


@dataclasses.dataclass(frozen=True)
class LoggerStyle:
    """How a logger writes the observations (each field a flag of ``pipeline export --strip-truth``)."""

    units: str = option("deg", help="of every hinge's angle", choices=tuple(UNITS))
    # Below half a record interval, so that stamps keep their order.
    jitter: float = option(0.0, help="s, each stamp moved by a uniform draw within +/- this (0: the grid's own "
                                     "stamps)")
    gap: float = option(1.0, help="s between one trajectory's last stamp and the next one's first, in a table")
    trajectories: int = option(0, help="the first this many trajectories of each split (0: all)")
    seed: int = option(0, help="of the jitter")

    def check(self, dt: float) -> None:
        """Raises DatasetError: an unknown unit, a jitter of half a record interval or more, a gap not above
        ``GAP_RECORDS`` record intervals (the importer would not split there), or a negative count."""
        from pipeline.data.importer import GAP_RECORDS

        if self.units not in UNITS:
            raise DatasetError(f"--units must be one of {', '.join(UNITS)}, got {self.units!r}")
        if not 0 <= self.jitter < dt / 2:
            raise DatasetError(f"--jitter {self.jitter:g} s must be >= 0 and below half the record interval "
                               f"({dt / 2:g} s), or the stamps change order")
        if not self.gap > GAP_RECORDS * dt + 2 * self.jitter:
            raise DatasetError(f"--gap {self.gap:g} s must exceed {GAP_RECORDS} record intervals ({GAP_RECORDS * dt:g} "
                               f"s) and the jitter, or the trajectories run together")
        if self.trajectories < 0:
            raise DatasetError(f"--trajectories must be >= 0, got {self.trajectories}")


@dataclasses.dataclass(frozen=True)
class LoggedEpisode:
    """One trajectory as logged: its split and index in the file, its stamps (jittered) and named columns, and the
    span of its grid (s: the last record's time before any jitter)."""

    split: str
    index: int
    span: float
    time: np.ndarray
    columns: dict[str, np.ndarray]
    units: dict[str, str]


def episodes(ds: Dataset, style: LoggerStyle) -> Iterator[LoggedEpisode]:
    """Every chosen trajectory's observations as its logger writes them, split after split, stamps from 0.

    Raises:
        DatasetError: a file without observations (``q_obs``, ``ctrl_obs``), or a style that does not fit it.
    """
    style.check(ds.dt)
    have = ds.arrays_in[ds.splits[0]]
    if Q_OBS not in have or CTRL_OBS not in have:
        raise DatasetError(f"{ds.path} has no observations (q_obs, ctrl_obs): make it with pipeline data --noise "
                           f"q=SIGMA")
    joints, q_units = ds.describe(Q_OBS)["names"], ds.describe(Q_OBS)["units"]
    actuators, u_units = ds.describe(CTRL_OBS)["names"], ds.describe(CTRL_OBS)["units"]
    units = {j: (style.units if u == "rad" else u) for j, u in zip(joints, q_units, strict=True)}
    units |= {a: u for a, u in zip(actuators, u_units, strict=True)}
    scale = np.array([UNITS[style.units] if u == "rad" else 1.0 for u in q_units])
    for split in ds.splits:
        n = ds.trajectories(split) if not style.trajectories else min(style.trajectories, ds.trajectories(split))
        a = ds.read(split, [Q_OBS, CTRL_OBS], trajectories=slice(0, n))
        t = ds.time(split)
        for i in range(n):
            rng = np.random.default_rng([style.seed, _STREAM, ds.splits.index(split), i])
            stamps = t + rng.uniform(-style.jitter, style.jitter, len(t)) if style.jitter else t.copy()
            columns = {j: a[Q_OBS][i, :, k] * scale[k] for k, j in enumerate(joints)}
            columns |= {u: a[CTRL_OBS][i, :, k] for k, u in enumerate(actuators)}
            yield LoggedEpisode(split=split, index=i, span=float(t[-1]), time=stamps, columns=columns, units=units)


def write_table(data: Path, out: Path, fmt: str, style: LoggerStyle, *, overwrite: bool = False) -> dict:
    """Writes a dataset's observations as one continuous log, a CSV or Parquet table, atomically.

    Returns:
        What was written: rows, trajectories per split, the columns and their units, the source file.

    Raises:
        DatasetError: an unknown format, an ``out`` that exists without ``overwrite``, a file without observations.
    """
    import pyarrow as pa
    import pyarrow.csv as csv
    import pyarrow.parquet as pq

    if fmt not in TABLE_FORMATS:
        raise DatasetError(f"unknown table format {fmt!r}: expected one of {TABLE_FORMATS}")
    out = Path(out)
    if out.exists() and not overwrite:
        raise DatasetError(f"{out} exists: pass --overwrite to replace it")
    with Dataset(data) as ds:
        pieces, start, counts = [], 0.0, {}
        for e in episodes(ds, style):
            pieces.append({TIME_COLUMN: start + e.time, **e.columns})
            start = float(start + e.span + style.gap)  # the next trajectory's first grid time
            counts[e.split] = counts.get(e.split, 0) + 1
            units = e.units
        source = ds.provenance()
    if not pieces:
        raise DatasetError(f"{data} has no trajectories to write")
    table = pa.table({k: np.concatenate([p[k] for p in pieces]) for k in pieces[0]})
    meta = {"source": source, "units": {TIME_COLUMN: "s", **units}, "style": dataclasses.asdict(style),
            "trajectories": counts}
    with atomic_path(out) as tmp:
        if fmt == "csv":  # a CSV has no place for metadata: its units are the importer's --units
            csv.write_csv(table, tmp)
        else:
            pq.write_table(table.replace_schema_metadata({b"tendon_finger": json.dumps(meta).encode()}), tmp)
    return {**meta, "rows": table.num_rows, "columns": table.column_names}
