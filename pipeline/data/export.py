"""A dataset file handed to other tools: the LeRobot v3 layout (parquet, written with pyarrow).

Every trajectory becomes an episode, in split order (train, val, test, test_ood), so each split is
a contiguous range of episodes (``info.json["splits"]``). A frame is one recorded sample:

    observation.state        [q, q']  (every joint's position, then its velocity)
    action                   ctrl     (held from this frame to the next, as in the HDF5 file)
    observation.momentum     p = M(q) q'
    observation.momentum_independent   p_ind (models with joint equalities only)
    observation.energy       [kinetic, potential]
    timestamp, frame_index, episode_index, index, task_index   (LeRobot's own)

Each feature carries LeRobot's ``dtype``, ``shape`` and ``names``, and, beyond LeRobot's keys, the
``units`` of each column from the file's schema-2 attributes. A task is the trajectory's
excitation kind (``free``, ``noise``, ``chirp``, ...). ``info.json["source"]`` names the HDF5 file
(path, sha256, schema version, model and its hash) the export came from.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pipeline.data.dataset import Dataset, DatasetError, sha256
from pipeline.files import atomic_dir

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000  # files per chunk folder (LeRobot's default)
DATA_FILE_MB = 100  # a data file is closed once it holds this much (LeRobot's default); episodes are never split
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
DTYPES = ("float32", "float64")
# LeRobot's bookkeeping columns, one value per frame.
INDEX_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}


def _pyarrow():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:  # rerun-sdk depends on it, so it is there wherever the package installed
        raise DatasetError("the LeRobot export writes parquet with pyarrow: pip install pyarrow") from None
    return pa, pq


# Each exported feature: the file's arrays it concatenates along the last axis, with the prefix of
# their column names (None: a per-sample scalar, named by its kind). A feature is exported where
# the file has all of its arrays (p_ind: models with joint equalities only).
FEATURE_ARRAYS = {
    "observation.state": (("q", "q."), ("qdot", "qdot.")),
    "action": (("ctrl", ""),),
    "observation.momentum": (("p", "p."),),
    "observation.momentum_independent": (("p_ind", "p."),),
    "observation.energy": (("energy_kinetic", None), ("energy_potential", None)),
}


def _exported(ds: Dataset) -> dict[str, tuple[tuple[str, str | None], ...]]:
    have = ds.arrays_in[ds.splits[0]]
    return {f: arrays for f, arrays in FEATURE_ARRAYS.items() if all(k in have for k, _ in arrays)}


def features(ds: Dataset, dtype: str = "float32") -> dict[str, dict]:
    """The export's feature table: {key: {dtype, shape, names, units}}, from the file's attributes."""
    out = {}
    for feature, arrays in _exported(ds).items():
        names, units = [], []
        for key, prefix in arrays:
            d = ds.describe(key)
            if prefix is None:
                names.append(key.removeprefix("energy_"))
                units.append(d["units"])
            else:
                names += [f"{prefix}{n}" for n in d["names"]]
                units += list(d["units"])
        out[feature] = {"dtype": dtype, "shape": [len(names)], "names": names, "units": units}
    return {**out, **INDEX_FEATURES}


def _frames(ds: Dataset, split: str) -> dict[str, np.ndarray]:
    """(trajectories, T, dim) values of every exported feature of one split."""
    exported = _exported(ds)
    a = ds.read(split, [k for arrays in exported.values() for k, _ in arrays])
    return {feature: np.concatenate([a[k] if a[k].ndim == 3 else a[k][..., None] for k, _ in arrays], axis=-1)
            for feature, arrays in exported.items()}


class _Stats:
    """Running min, max, mean and std over frames (LeRobot's stats.json), exact in float64."""

    def __init__(self):
        self.min, self.max, self.sum, self.sumsq, self.count = {}, {}, {}, {}, 0

    def add(self, columns: dict[str, np.ndarray]) -> None:
        for key, v in columns.items():
            v = np.asarray(v, dtype=np.float64).reshape(len(v), -1)
            lo, hi, total, squares = v.min(0), v.max(0), v.sum(0), (v * v).sum(0)
            if key not in self.min:
                self.min[key], self.max[key], self.sum[key], self.sumsq[key] = lo, hi, total, squares
            else:
                self.min[key] = np.minimum(self.min[key], lo)
                self.max[key] = np.maximum(self.max[key], hi)
                self.sum[key], self.sumsq[key] = self.sum[key] + total, self.sumsq[key] + squares
        self.count += len(next(iter(columns.values())))

    def to_dict(self) -> dict[str, dict[str, list]]:
        out = {}
        for key in self.min:
            mean = self.sum[key] / self.count
            std = np.sqrt(np.maximum(self.sumsq[key] / self.count - mean * mean, 0.0))
            out[key] = {"min": self.min[key].tolist(), "max": self.max[key].tolist(), "mean": mean.tolist(),
                        "std": std.tolist(), "count": [self.count]}
        return out


def _tasks_table(pa, kinds: list[str]):
    """meta/tasks.parquet: ``task_index`` and ``task`` columns, with the pandas metadata that makes
    ``pd.read_parquet`` index the table by task, as LeRobot reads it (``tasks.loc[task].task_index``)."""
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
                            "metadata": {"encoding": "UTF-8"}}],
        "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64",
                     "metadata": None},
                    {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object",
                     "metadata": None}],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    table = pa.table({"task_index": pa.array(range(len(kinds)), pa.int64()), "task": pa.array(kinds, pa.string())})
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


def export_lerobot(data: Path, out: Path, *, dtype: str = "float32", overwrite: bool = False) -> dict:
    """Writes a dataset file as a LeRobot v3 folder, atomically (nothing is left of a failed export).

    Args:
        data: the schema-2 ``.h5`` file.
        out: the folder to write.
        dtype: of the float features: ``float32`` (LeRobot's convention: what its policies take) or
            ``float64`` (every value exactly as MuJoCo computed it).
        overwrite: replace an existing ``out``.

    Returns:
        The written ``meta/info.json``.

    Raises:
        DatasetError: an unreadable file, an unknown dtype, or an ``out`` that exists without ``overwrite``.
    """
    if dtype not in DTYPES:
        raise DatasetError(f"unknown dtype {dtype!r}: expected one of {DTYPES}")
    out = Path(out)
    if out.exists() and not overwrite:
        raise DatasetError(f"{out} exists: pass --overwrite to replace it")
    if not (out.parent if str(out.parent) else Path(".")).is_dir():
        raise DatasetError(f"cannot write {out}: folder {out.parent} does not exist")
    pa, pq = _pyarrow()
    ds = Dataset(data)
    feats = features(ds, dtype)
    fps = 1.0 / ds.dt
    fps = int(round(fps)) if abs(fps - round(fps)) < 1e-9 else fps
    kinds = sorted({e["kind"] for s in ds.splits for e in ds.excitation(s)})
    task_of = {kind: i for i, kind in enumerate(kinds)}
    float_type = pa.float32() if dtype == "float32" else pa.float64()
    schema = pa.schema([(k, pa.list_(float_type, f["shape"][0])) for k, f in feats.items() if k not in INDEX_FEATURES]
                       + [("timestamp", pa.float32())] + [(k, pa.int64()) for k in INDEX_FEATURES if k != "timestamp"])
    stats, episodes, splits = _Stats(), [], {}
    with atomic_dir(out) as tmp:
        writer, file_bytes, chunk, file = None, 0, 0, 0
        frame = 0
        for split in ds.splits:
            first = len(episodes)
            values, excitation = _frames(ds, split), ds.excitation(split)
            n, T = next(iter(values.values())).shape[:2]
            t = ds.time(split).astype(np.float32)
            for e in range(n):
                columns = {k: v[e].astype(dtype) for k, v in values.items()}
                columns.update(timestamp=t, frame_index=np.arange(T), episode_index=np.full(T, len(episodes)),
                               index=frame + np.arange(T), task_index=np.full(T, task_of[excitation[e]["kind"]]))
                table = pa.table({k: (pa.FixedSizeListArray.from_arrays(pa.array(v.reshape(-1)), v.shape[1])
                                      if v.ndim == 2 else pa.array(v)) for k, v in columns.items()}, schema=schema)
                if writer is not None and file_bytes + table.nbytes > DATA_FILE_MB * 2**20:
                    writer.close()
                    writer, file_bytes = None, 0
                    file = file + 1 if file + 1 < CHUNKS_SIZE else 0
                    chunk += file == 0
                if writer is None:
                    path = tmp / DATA_PATH.format(chunk_index=chunk, file_index=file)
                    path.parent.mkdir(parents=True, exist_ok=True)
                    writer = pq.ParquetWriter(path, schema)
                writer.write_table(table)
                file_bytes += table.nbytes
                stats.add(columns)
                episodes.append({"episode_index": len(episodes), "tasks": [excitation[e]["kind"]], "length": T,
                                 "data/chunk_index": chunk, "data/file_index": file, "dataset_from_index": frame,
                                 "dataset_to_index": frame + T, "meta/episodes/chunk_index": 0,
                                 "meta/episodes/file_index": 0, "split": split})
                frame += T
            splits[split] = f"{first}:{len(episodes)}"
        if writer is not None:
            writer.close()
        (tmp / "meta/episodes/chunk-000").mkdir(parents=True)
        pq.write_table(pa.Table.from_pylist(episodes), tmp / EPISODES_PATH)
        pq.write_table(_tasks_table(pa, kinds), tmp / "meta/tasks.parquet")
        info = {
            "codebase_version": CODEBASE_VERSION, "robot_type": ds.attrs["model_name"],
            "total_episodes": len(episodes), "total_frames": frame, "total_tasks": len(kinds),
            "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": DATA_FILE_MB, "video_files_size_in_mb": 500,
            "fps": fps, "splits": splits, "data_path": DATA_PATH, "video_path": None, "features": feats,
            "source": {"path": str(ds.path), "sha256": sha256(ds.path), "schema_version": ds.attrs["schema_version"],
                       "model_name": ds.attrs["model_name"], "model_sha256": ds.attrs["model_sha256"],
                       "record_dt": ds.dt, "created_utc": ds.attrs["created_utc"]},
        }
        (tmp / "meta/info.json").write_text(json.dumps(info, indent=4) + "\n")
        (tmp / "meta/stats.json").write_text(json.dumps(stats.to_dict(), indent=4) + "\n")
    ds.close()
    return info
