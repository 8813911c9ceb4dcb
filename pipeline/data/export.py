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

import json
from pathlib import Path

import numpy as np

from pipeline.data.dataset import Dataset, DatasetError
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


# LeRobot's statistics (lerobot/datasets/compute_stats.py): per feature min, max, mean, std, count and
# the quantiles of DEFAULT_QUANTILES, keyed as its RunningQuantileStats names them.
QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
# RunningQuantileStats' num_quantile_bins: its quantiles are read off a histogram of this many bins.
QUANTILE_BINS = 5000
# The margin it puts around [min, max] for the histogram's outer edges.
QUANTILE_EDGE_PAD = 1e-10


def _histogram_quantiles(x: np.ndarray) -> dict[str, np.ndarray]:
    """Each column's QUANTILES of ``x`` (n, d), n >= 2, by LeRobot's histogram method.

    Followed step for step (``RunningQuantileStats`` over one batch, as ``compute_episode_stats``
    calls it), so that QUANTILES normalization and LeRobot's tools see the numbers its own writer
    would store: ``QUANTILE_BINS`` equal bins over [min - pad, max + pad], the first bin whose
    cumulative count reaches ``q * n``, and linear interpolation inside it. The estimate lies in the
    bin that holds the ``ceil(q n)``-th smallest value, so it is within one bin width of it. ``x`` is
    float64: from float32 frames LeRobot's edges round differently, which can move an estimate by up
    to two bin widths (each estimate is within one of the same value).
    """
    n = len(x)
    out = {key: np.empty(x.shape[1]) for key in QUANTILES}
    for j, column in enumerate(x.T):
        edges = np.linspace(column.min() - QUANTILE_EDGE_PAD, column.max() + QUANTILE_EDGE_PAD, QUANTILE_BINS + 1)
        cumsum = np.cumsum(np.histogram(column, bins=edges)[0])
        for key, q in QUANTILES.items():
            target = q * n
            i = int(np.searchsorted(cumsum, target))
            if i == 0:
                out[key][j] = edges[0]
            elif i >= len(cumsum):
                out[key][j] = edges[-1]
            else:
                before, inside = cumsum[i - 1], cumsum[i] - cumsum[i - 1]
                fraction = (target - before) / inside if inside else 0.0
                out[key][j] = edges[i] + fraction * (edges[i + 1] - edges[i])
    return out


def _feature_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """One feature's statistics over one episode's frames, each an array of the feature's width.

    As LeRobot's ``get_feature_stats`` (axis 0): ``min``/``max`` keep the feature's dtype (integers
    stay integers), ``count`` is ``[n]``, and an episode of fewer than 2 frames takes its mean for
    every quantile. Mean and std are numpy's, in float64 on the stored values: LeRobot's one-pass
    ``sqrt(E[x^2] - mean^2)``, accumulated in the feature's dtype (float32 by default), approximates
    the same numbers.
    """
    x = values.reshape(len(values), -1)
    wide = x.astype(np.float64)
    stats = {"min": x.min(0), "max": x.max(0), "mean": wide.mean(0), "std": wide.std(0),
             "count": np.array([len(x)], dtype=np.int64)}
    quantiles = _histogram_quantiles(wide) if len(x) >= 2 else {key: stats["mean"].copy() for key in QUANTILES}
    return {**stats, **quantiles}


def _aggregate(episodes: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """One feature's dataset-wide statistics from its per-episode ones, as LeRobot's
    ``aggregate_feature_stats`` merges them: its writer (``save_episode``), ``split_dataset`` and
    ``aggregate_datasets`` all rebuild ``stats.json`` this way from ``meta/episodes``.

    Min and max are exact; mean and std are exact too (the count-weighted mean, and the parallel
    variance: within-episode variance plus the spread of the episode means). The quantiles are the
    count-weighted mean of the episodes' quantiles, not quantiles of all frames: what LeRobot stores,
    and what its tools would write again from these columns. (Its writer merges one episode at a time,
    ``aggregate_stats([stats, episode])``; that is the same sums, in another rounding order.)
    """
    counts = np.array([e["count"] for e in episodes], dtype=np.int64)  # (episodes, 1): broadcasts over columns
    total = counts.sum()
    means = np.stack([e["mean"] for e in episodes])
    mean = (means * counts).sum(0) / total
    variance = ((np.stack([e["std"] for e in episodes]) ** 2 + (means - mean) ** 2) * counts).sum(0) / total
    out = {"min": np.min([e["min"] for e in episodes], axis=0), "max": np.max([e["max"] for e in episodes], axis=0),
           "mean": mean, "std": np.sqrt(variance), "count": np.array([total], dtype=np.int64)}
    for key in QUANTILES:
        out[key] = (np.stack([e[key] for e in episodes]) * counts).sum(0) / total
    return out


def _episode_columns(stats: dict[str, dict[str, np.ndarray]]) -> dict[str, list]:
    """An episode's statistics as ``meta/episodes`` columns, ``stats/<feature>/<stat>``: LeRobot's
    ``flatten_dict({"stats": ...})`` of them, each a list (float64, or int64 for ``count`` and an
    integer feature's ``min``/``max``), as its ``_flush_metadata_buffer`` writes them with pyarrow."""
    return {f"stats/{feature}/{stat}": value.tolist() for feature, s in stats.items() for stat, value in s.items()}


def _stats_json(episodes: list[dict[str, dict[str, np.ndarray]]]) -> dict[str, dict[str, list]]:
    """``meta/stats.json``: every feature's per-episode statistics merged (``_aggregate``)."""
    return {feature: {stat: value.tolist() for stat, value in _aggregate([e[feature] for e in episodes]).items()}
            for feature in episodes[0]}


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
        "count and the quantiles " + ", ".join(QUANTILES) + " (LeRobot's histogram estimates; dataset-wide, "
        "the count-weighted mean of the episodes' quantiles, as LeRobot merges them).", "",
        "## Dataset Structure", "",
        "[meta/info.json](meta/info.json):", "```json", json.dumps(info, indent=4), "```",
    ]
    return "\n".join(front + [""] + body) + "\n"


def export_lerobot(data: Path, out: Path, *, dtype: str = "float32", overwrite: bool = False,
                   license: str = CARD_LICENSE) -> dict:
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
    # A feature of shape [1] is a plain value per frame: LeRobot's reader (get_hf_features_from_features)
    # declares it a scalar and cannot cast a one-element list to one.
    schema = pa.schema([(k, pa.list_(float_type, f["shape"][0]) if f["shape"][0] > 1 else float_type)
                        for k, f in feats.items() if k not in INDEX_FEATURES]
                       + [("timestamp", pa.float32())] + [(k, pa.int64()) for k in INDEX_FEATURES if k != "timestamp"])
    stats, episodes, splits = [], [], {}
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
                                      if v.ndim == 2 and v.shape[1] > 1 else pa.array(v.reshape(-1)))
                                  for k, v in columns.items()}, schema=schema)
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
                stats.append({k: _feature_stats(v) for k, v in columns.items()})
                episodes.append({"episode_index": len(episodes), "tasks": [excitation[e]["kind"]], "length": T,
                                 "data/chunk_index": chunk, "data/file_index": file, "dataset_from_index": frame,
                                 "dataset_to_index": frame + T, **_episode_columns(stats[-1]),
                                 "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0, "split": split})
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
            "source": ds.provenance(),
        }
        (tmp / "meta/info.json").write_text(json.dumps(info, indent=4) + "\n")
        (tmp / "meta/stats.json").write_text(json.dumps(_stats_json(stats), indent=4) + "\n")
        (tmp / "README.md").write_text(dataset_card(info, license=license))
    ds.close()
    return info
