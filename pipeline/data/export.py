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

Statistics follow LeRobot's writer (lerobot 0.4.4, ``datasets/compute_stats.py``): each episode's
min, max, mean, std, count and quantiles q01, q10, q50, q90, q99 (histogram estimates) go into
``meta/episodes`` as ``stats/<feature>/<stat>`` columns, and ``stats.json`` is their merge, the way
LeRobot's own tools (``split_dataset``, ``aggregate_datasets``) rebuild it. ``README.md`` is a
Hugging Face dataset card laid out as LeRobot's, with the provenance.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.data import lerobot_stats, logger
from pipeline.data.dataset import Dataset, DatasetError
from pipeline.data.logger import LoggerStyle
from pipeline.data.schema import CTRL_OBS, Q_OBS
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


# The dataset card's front matter, as LeRobot's ``create_lerobot_dataset_card`` fills huggingface_hub's
# DatasetCardData. A dataset's license is its owner's to choose (the data of a user's own MJCF is
# theirs): "unknown", the hub's identifier for none chosen, unless ``--license`` says.
CARD_LICENSE = "unknown"
CARD_TAGS = ("LeRobot", "tendon-finger", "mujoco", "simulation")
CARD_DATA_FILES = "data/*/*.parquet"


def _yaml_scalar(text: str) -> str:
    # JSON strings are YAML scalars: quote only what plain YAML could misread.
    return text if text.replace("-", "").replace("_", "").replace(".", "").isalnum() else json.dumps(text)


def dataset_card(info: dict, *, license: str = CARD_LICENSE) -> str:
    """The folder's ``README.md``: a Hugging Face dataset card laid out as LeRobot's own.

    Its front matter carries LeRobot's keys (``license``, ``task_categories: [robotics]``, ``tags``
    starting with ``LeRobot``, and a ``default`` config over ``data/*/*.parquet``); its body gives the
    provenance (source file and sha256, model and its hash), the splits as episode ranges, each
    feature's names and units, and ``meta/info.json`` whole, as LeRobot's card shows it.

    Args:
        info: the export's ``meta/info.json``.
        license: the card's license identifier (the hub's, e.g. ``mit``, ``cc-by-4.0``).
    """
    source = info["source"]
    tags = [*CARD_TAGS, source["model_name"]]
    front = ["---",
             "# For reference on dataset card metadata, see the spec: "
             "https://github.com/huggingface/hub-docs/blob/main/datasetcard.md?plain=1",
             "# Doc / guide: https://huggingface.co/docs/hub/datasets-cards",
             f"license: {_yaml_scalar(license)}", "task_categories:", "- robotics", "tags:",
             *(f"- {_yaml_scalar(t)}" for t in tags),
             "configs:", "- config_name: default", f"  data_files: {CARD_DATA_FILES}", "---"]
    splits = ["| split | episodes (first:last+1) |", "|---|---|",
              *(f"| {name} | {span} |" for name, span in info["splits"].items())]
    feats = ["| feature | dtype | shape | names | units |", "|---|---|---|---|---|",
             *(f"| `{k}` | {f['dtype']} | {f['shape']} | {', '.join(f['names'] or []) or '-'} | "
               f"{', '.join(f.get('units', [])) or '-'} |" for k, f in info["features"].items())]
    body = [
        "This dataset was exported by tendon-finger (`python -m pipeline export --format lerobot`) in the "
        f"[LeRobot](https://github.com/huggingface/lerobot) {info['codebase_version']} format.", "",
        "## Dataset Description", "",
        f"MuJoCo simulation of the `{source['model_name']}` model: {info['total_episodes']} episodes (one per "
        f"trajectory), {info['total_frames']} frames at {info['fps']} fps; a task is the excitation kind.", "",
        f"- **Source file:** `{source['path']}`",
        f"- **Source sha256:** `{source['sha256']}`",
        f"- **Model:** `{source['model_name']}` (MJCF sha256 `{source['model_sha256']}`)",
        f"- **Schema version:** {source['schema_version']}, created {source['created_utc']} (UTC)",
        f"- **License:** {license}", "",
        "### Splits", "", *splits, "",
        "### Features", "", *feats, "",
        "`meta/stats.json` and the `stats/<feature>/<stat>` columns of `meta/episodes` hold min, max, mean, std, "
        "count and the quantiles " + ", ".join(lerobot_stats.QUANTILES) + " (LeRobot's histogram estimates; "
        "dataset-wide, the count-weighted mean of the episodes' quantiles, as LeRobot merges them).", "",
        "## Dataset Structure", "",
        "[meta/info.json](meta/info.json):", "```json", json.dumps(info, indent=4), "```",
    ]
    return "\n".join(front + [""] + body) + "\n"


def export_lerobot(data: Path, out: Path, *, dtype: str = "float32", overwrite: bool = False,
                   license: str = CARD_LICENSE, observed: LoggerStyle | None = None) -> dict:
    """Writes a dataset file as a LeRobot v3 folder, atomically (nothing is left of a failed export).

    The folder holds the frames, LeRobot's metadata and statistics (per episode in ``meta/episodes``,
    merged in ``meta/stats.json``) and a dataset card, ``README.md``.

    Args:
        data: the schema-2 ``.h5`` file.
        out: the folder to write.
        dtype: of the float features: ``float32`` (LeRobot's convention: what its policies take) or
            ``float64`` (every value exactly as MuJoCo computed it).
        overwrite: replace an existing ``out``.
        license: the dataset card's license identifier (default: none chosen).
        observed: the truth stripped (``pipeline.data.logger``): each episode's ``observation.state`` is the
            observed angles and ``action`` the observed controls, named as the MJCF names them, in the style's
            units, with its jitter on the timestamps; nothing the simulator alone knows is written.

    Returns:
        The written ``meta/info.json``.

    Raises:
        DatasetError: an unreadable file, an unknown dtype, or an ``out`` that exists without ``overwrite``.
    """
    out = _check_request(Path(out), dtype, overwrite)
    pa, pq = _pyarrow()
    ds = Dataset(data)
    if observed is None and ds.observation_only:
        ds.close()
        raise DatasetError(f"{data} holds recorded logs (truth: none): export its observations with --strip-truth")
    if observed is not None:
        observed.check(ds.dt)
    layout = _layout(pa, ds, dtype, None if observed is None else observed_features(ds, observed, dtype))
    with atomic_dir(out) as tmp:
        files = _DataFiles(pq, tmp, layout.schema)
        frames = None if observed is None else _logged_frames(ds, observed)
        episodes = _write_frames(pa, ds, layout, files, frames)
        files.close()
        info = _info(ds, layout, episodes)
        _write_meta(pa, pq, tmp, layout, episodes, info, license)
    ds.close()
    return info


def _check_request(out: Path, dtype: str, overwrite: bool) -> Path:
    """Refuses an unknown dtype or an ``out`` that cannot be written, before anything is read."""
    if dtype not in DTYPES:
        raise DatasetError(f"unknown dtype {dtype!r}: expected one of {DTYPES}")
    if out.exists() and not overwrite:
        raise DatasetError(f"{out} exists: pass --overwrite to replace it")
    if not (out.parent if str(out.parent) else Path(".")).is_dir():
        raise DatasetError(f"cannot write {out}: folder {out.parent} does not exist")
    return out


@dataclass(frozen=True)
class _Layout:
    """What every episode of an export shares.

    Attributes:
        dtype: of the float features.
        features: ``meta/info.json``'s feature table (``features``).
        schema: the frames' pyarrow schema, in the feature table's order.
        kinds: the excitation kinds, sorted: a task's index is its place here.
        fps: recorded samples per second (an integer where the record interval gives one).
    """

    dtype: str
    features: dict[str, dict]
    schema: Any
    kinds: list[str]
    fps: int | float

    def task_index(self, kind: str) -> int:
        return self.kinds.index(kind)


def observed_features(ds: Dataset, style: LoggerStyle, dtype: str = "float32") -> dict[str, dict]:
    """The feature table of an export with the truth stripped: ``observation.state`` the observed angles,
    ``action`` the observed controls, each column named as its joint or actuator, in the style's units."""
    first = next(logger.episodes(ds, dataclasses.replace(style, trajectories=1)))
    joints, actuators = ds.describe(Q_OBS)["names"], ds.describe(CTRL_OBS)["names"]
    out = {feature: {"dtype": dtype, "shape": [len(names)], "names": list(names),
                     "units": [first.units[n] for n in names]}
           for feature, names in (("observation.state", joints), ("action", actuators))}
    return {**out, **INDEX_FEATURES}


def _logged_frames(ds: Dataset, style: LoggerStyle):
    """(split, index, {feature: (T, dim)}, stamps) of every trajectory as its logger writes it."""
    joints, actuators = ds.describe(Q_OBS)["names"], ds.describe(CTRL_OBS)["names"]
    for e in logger.episodes(ds, style):
        yield e.split, e.index, {"observation.state": np.stack([e.columns[j] for j in joints], -1),
                                 "action": np.stack([e.columns[a] for a in actuators], -1)}, e.time


def _layout(pa, ds: Dataset, dtype: str, feats: dict[str, dict] | None = None) -> _Layout:
    """The export's metadata, read off the file before any frame is written."""
    feats = features(ds, dtype) if feats is None else feats
    fps = 1.0 / ds.dt
    fps = int(round(fps)) if abs(fps - round(fps)) < 1e-9 else fps
    kinds = sorted({e["kind"] for s in ds.splits for e in ds.excitation(s)})
    float_type = pa.float32() if dtype == "float32" else pa.float64()
    # A feature of shape [1] is a plain value per frame: LeRobot's reader (get_hf_features_from_features)
    # declares it a scalar and cannot cast a one-element list to one.
    schema = pa.schema([(k, pa.list_(float_type, f["shape"][0]) if f["shape"][0] > 1 else float_type)
                        for k, f in feats.items() if k not in INDEX_FEATURES]
                       + [("timestamp", pa.float32())] + [(k, pa.int64()) for k in INDEX_FEATURES if k != "timestamp"])
    return _Layout(dtype=dtype, features=feats, schema=schema, kinds=kinds, fps=fps)


@dataclass
class _Episodes:
    """What the frames leave for the metadata: each episode's ``meta/episodes`` row and statistics,
    each split's episode range (``first:last+1``) and the frames written so far."""

    rows: list[dict] = field(default_factory=list)
    stats: list[dict[str, dict[str, np.ndarray]]] = field(default_factory=list)
    splits: dict[str, str] = field(default_factory=dict)
    frames: int = 0

    def add(self, split: str, kind: str, columns: dict[str, np.ndarray], chunk: int, file: int) -> None:
        """Records one episode, its ``columns`` as written to data file ``file`` of ``chunk``."""
        T = len(columns["frame_index"])
        self.stats.append({k: lerobot_stats.feature_stats(v) for k, v in columns.items()})
        self.rows.append({"episode_index": len(self.rows), "tasks": [kind], "length": T,
                          "data/chunk_index": chunk, "data/file_index": file, "dataset_from_index": self.frames,
                          "dataset_to_index": self.frames + T, **lerobot_stats.episode_columns(self.stats[-1]),
                          "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0, "split": split})
        self.frames += T


class _DataFiles:
    """The parquet files under ``data/``: one open at a time, closed once the next episode would take
    it past ``DATA_FILE_MB``, so an episode is never split across files."""

    def __init__(self, pq, root: Path, schema):
        self._pq, self._root, self._schema = pq, root, schema
        self._writer, self._bytes = None, 0
        self.chunk, self.file = 0, 0  # where the last table went

    def write(self, table) -> None:
        if self._writer is not None and self._bytes + table.nbytes > DATA_FILE_MB * 2**20:
            self.close()
            self.file = self.file + 1 if self.file + 1 < CHUNKS_SIZE else 0
            self.chunk += self.file == 0
        if self._writer is None:
            path = self._root / DATA_PATH.format(chunk_index=self.chunk, file_index=self.file)
            path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = self._pq.ParquetWriter(path, self._schema)
        self._writer.write_table(table)
        self._bytes += table.nbytes

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
        self._writer, self._bytes = None, 0


def _write_frames(pa, ds: Dataset, layout: _Layout, files: _DataFiles, frames=None) -> _Episodes:
    """Every trajectory as an episode, split after split, into ``files``; ``frames`` (``_logged_frames``) gives
    each one's features and stamps where they are not the file's own arrays."""
    episodes = _Episodes()
    if frames is not None:
        first: dict[str, int] = {}
        excitation = {split: ds.excitation(split) for split in ds.splits}  # read once, not per episode
        for split, index, values, stamps in frames:
            first.setdefault(split, len(episodes.rows))
            kind = excitation[split][index]["kind"]
            columns = _episode_frames(values, stamps.astype(np.float32), layout.dtype, episode=len(episodes.rows),
                                      frame=episodes.frames, task=layout.task_index(kind))
            files.write(_frames_table(pa, columns, layout.schema))
            episodes.add(split, kind, columns, files.chunk, files.file)
            episodes.splits[split] = f"{first[split]}:{len(episodes.rows)}"
        return episodes
    for split in ds.splits:
        first = len(episodes.rows)
        values, excitation = _frames(ds, split), ds.excitation(split)
        t = ds.time(split).astype(np.float32)
        for e in range(len(next(iter(values.values())))):
            kind = excitation[e]["kind"]
            columns = _episode_frames({k: v[e] for k, v in values.items()}, t, layout.dtype,
                                      episode=len(episodes.rows), frame=episodes.frames, task=layout.task_index(kind))
            files.write(_frames_table(pa, columns, layout.schema))
            episodes.add(split, kind, columns, files.chunk, files.file)
        episodes.splits[split] = f"{first}:{len(episodes.rows)}"
    return episodes


def _episode_frames(values: dict[str, np.ndarray], t: np.ndarray, dtype: str, *, episode: int, frame: int,
                    task: int) -> dict[str, np.ndarray]:
    """One episode's columns: its features (T, dim) in ``dtype``, then LeRobot's bookkeeping, each (T,).

    Args:
        values: the episode's features, each (T, dim).
        t: (T,) float32 s, the sample times.
        dtype: of the features.
        episode: the episode's index.
        frame: the dataset-wide index of its first frame.
        task: its task's index.
    """
    T = len(next(iter(values.values())))
    columns = {k: v.astype(dtype) for k, v in values.items()}
    columns.update(timestamp=t, frame_index=np.arange(T), episode_index=np.full(T, episode),
                   index=frame + np.arange(T), task_index=np.full(T, task))
    return columns


def _frames_table(pa, columns: dict[str, np.ndarray], schema):
    """One episode's frames as a pyarrow table: a column of width above one as fixed-size lists."""
    return pa.table({k: (pa.FixedSizeListArray.from_arrays(pa.array(v.reshape(-1)), v.shape[1])
                         if v.ndim == 2 and v.shape[1] > 1 else pa.array(v.reshape(-1)))
                     for k, v in columns.items()}, schema=schema)


def _info(ds: Dataset, layout: _Layout, episodes: _Episodes) -> dict:
    """``meta/info.json``: LeRobot's keys, and the ``source`` file the export came from."""
    return {
        "codebase_version": CODEBASE_VERSION, "robot_type": ds.attrs["model_name"],
        "total_episodes": len(episodes.rows), "total_frames": episodes.frames, "total_tasks": len(layout.kinds),
        "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": DATA_FILE_MB, "video_files_size_in_mb": 500,
        "fps": layout.fps, "splits": episodes.splits, "data_path": DATA_PATH, "video_path": None,
        "features": layout.features, "source": ds.provenance(),
    }


def _write_meta(pa, pq, root: Path, layout: _Layout, episodes: _Episodes, info: dict, license: str) -> None:
    """``meta/`` (the episodes and tasks tables, ``info.json``, ``stats.json``) and the dataset card."""
    (root / "meta/episodes/chunk-000").mkdir(parents=True)
    pq.write_table(pa.Table.from_pylist(episodes.rows), root / EPISODES_PATH)
    pq.write_table(_tasks_table(pa, layout.kinds), root / "meta/tasks.parquet")
    (root / "meta/info.json").write_text(json.dumps(info, indent=4) + "\n")
    (root / "meta/stats.json").write_text(json.dumps(lerobot_stats.stats_json(episodes.stats), indent=4) + "\n")
    (root / "README.md").write_text(dataset_card(info, license=license))


def summary(info: dict) -> str:
    """One line on an export, from its ``meta/info.json`` (LeRobot's layout)."""
    splits = ", ".join(f"{s} {r}" for s, r in info["splits"].items())
    return (f"LeRobot {info['codebase_version']}, {info['total_episodes']} episodes ({splits}), "
            f"{info['total_frames']} frames at {info['fps']} fps")
