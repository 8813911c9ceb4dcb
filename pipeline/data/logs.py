"""A real finger's logs as read: CSV, Parquet, NumPy ``.npz`` or a LeRobot v3 folder, each as timestamped episodes
of named columns, checked cell by cell.

What a logger writes is a table: a timestamp column and one column per signal (encoder angles, commanded
tensions), in the logger's own names and units. ``read_log`` gives every source the same shape, a ``Log`` of
``Episode``s (a file is one episode; a LeRobot folder has its own, by ``episode_index``), and refuses, in one line
naming the file, the row and the column, what no resampling can repair: an empty file, an empty or NaN cell, a
column that is not numeric, timestamps that go backwards or repeat. Rows are counted from 1, the header not
counted (a CSV file's row r is its line r + 1); a LeRobot frame is named by its episode and frame index too.

A LeRobot folder's signals are its ``observation.state`` and ``action`` columns, split into one column per name
that ``meta/info.json`` gives them (as ``pipeline.data.export`` writes them, with their ``units`` where given).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from pipeline.data.dataset import DatasetError, sha256

FORMATS = ("csv", "parquet", "npz", "lerobot")
TIME_COLUMNS = ("timestamp", "time", "t")  # looked for in this order where no --time column is named
LEROBOT_SIGNALS = ("observation.state", "action")  # the features whose named columns are a LeRobot log's signals
LEROBOT_BOOKKEEPING = ("frame_index", "episode_index", "index", "task_index")


class LogError(DatasetError):
    """Logs that cannot be imported (one line naming the file and, where it is one cell, its row and column)."""


@dataclasses.dataclass(frozen=True)
class Episode:
    """One stretch of a log: its timestamps and signals, each (T,).

    Attributes:
        episode: the LeRobot episode index, or None for a file that is one episode.
        rows: (T,) each sample's row in its source, counted from 1, for messages.
        time: (T,) s, strictly increasing.
        columns: {column name: (T,) values}, float64, finite.
    """

    episode: int | None
    rows: np.ndarray
    time: np.ndarray
    columns: Mapping[str, np.ndarray]


@dataclasses.dataclass(frozen=True)
class Log:
    """One source's episodes, with what it says of itself.

    Attributes:
        path: the file or folder.
        format: one of ``FORMATS``.
        sha256: of the file, or of a LeRobot folder's ``meta/info.json`` and data files (each listed in
            ``files``).
        time_column: the column the timestamps came from.
        columns: the signal columns, in the source's order.
        units: {column: unit} where the source states them (a LeRobot feature's ``units``).
        files: {relative path: sha256} of every file read.
    """

    path: Path
    format: str
    sha256: str
    time_column: str
    columns: tuple[str, ...]
    units: Mapping[str, str]
    episodes: tuple[Episode, ...]
    files: Mapping[str, str]

    def where(self, episode: Episode, index: int, column: str | None = None) -> str:
        """A sample's place, as messages name it: file, row (episode and frame for LeRobot) and column."""
        return place(self.path, int(episode.rows[index]), episode.episode, index, column)


def place(path: Path, row: int, episode: int | None = None, frame: int | None = None, column: str | None = None
          ) -> str:
    """Where a cell is, as every message names it: the file, its row (a LeRobot frame's episode and frame index too)
    and its column."""
    at = f"{path}: row {row}"
    if episode is not None:
        at += f" (episode {episode}, frame {frame})"
    return at + (f", column {column!r}" if column is not None else "")


SUFFIXES = (".csv", ".parquet", ".pq", ".npz")  # a log file's, in a folder of them


def log_sources(paths: Sequence[Path]) -> list[Path]:
    """Every source the paths name, in order: a file; a LeRobot folder (one with ``meta/info.json``); and a folder
    of log files, each of its ``SUFFIXES`` files, by name.

    Raises:
        LogError: a folder with neither, or a source named twice (its trajectories would be in two splits).
    """
    out: list[Path] = []
    for path in map(Path, paths):
        if path.is_dir() and not (path / "meta" / "info.json").is_file():
            found = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in SUFFIXES)
            if not found:
                raise LogError(f"{path}: a folder with no .csv, .parquet or .npz logs and no meta/info.json (a "
                               f"LeRobot dataset)")
            out += found
        else:
            out.append(path)
    seen: set[Path] = set()
    for path in out:
        if path.resolve() in seen:
            raise LogError(f"{path}: given twice (its trajectories would be imported twice)")
        seen.add(path.resolve())
    return out


def source_format(path: Path) -> str:
    """A source's format from what it is: a folder is a LeRobot dataset, a file is read by its suffix.

    Raises:
        LogError: a missing source or a suffix none of ``FORMATS`` reads.
    """
    path = Path(path)
    if path.is_dir():
        return "lerobot"
    if not path.is_file():
        raise LogError(f"{path}: no such file or folder")
    suffix = path.suffix.lower().lstrip(".")
    if suffix in ("csv", "parquet", "npz"):
        return suffix
    if suffix == "pq":
        return "parquet"
    raise LogError(f"{path}: cannot tell its format from the suffix {path.suffix!r}: expected .csv, .parquet, .npz "
                   f"or a LeRobot folder")


def read_log(path: Path, *, time_column: str | None = None, time_scale: float = 1.0) -> Log:
    """Reads one source (``source_format``) and checks every cell.

    Args:
        path: a ``.csv``, ``.parquet`` or ``.npz`` file, or a LeRobot v3 folder.
        time_column: the timestamps' column (default: the first of ``TIME_COLUMNS`` the source has; a LeRobot
            folder's is ``timestamp``).
        time_scale: s per unit of the timestamps (1e-3 for ms).

    Raises:
        LogError: an empty or unreadable source, a LeRobot folder without ``meta/info.json``, no timestamp column,
            an empty or non-finite cell, a column that is not numeric, or timestamps that go backwards or repeat.
    """
    path = Path(path)
    fmt = source_format(path)
    if fmt == "lerobot":
        if time_scale != 1.0:
            raise LogError(f"{path}: a LeRobot folder's timestamps are in s: --time-unit is a CSV, Parquet or .npz "
                           f"log's")
        return _lerobot(path)
    if path.stat().st_size == 0:
        raise LogError(f"{path}: the file is empty")
    table = {"csv": _csv, "parquet": _parquet, "npz": _npz}[fmt](path)
    names = list(table)
    if not names or len(next(iter(table.values()))) == 0:
        raise LogError(f"{path}: the file holds no rows")
    time_name = _time_column(path, names, time_column)
    episode = _episode(path, None, np.arange(1, len(table[time_name]) + 1), table, time_name, time_scale=time_scale)
    columns = tuple(n for n in names if n != time_name)
    return Log(path=path, format=fmt, sha256=sha256(path), time_column=time_name, columns=columns, units={},
               episodes=(episode,), files={path.name: sha256(path)})


def _time_column(path: Path, names: list[str], given: str | None) -> str:
    if given is not None:
        if given not in names:
            raise LogError(f"{path}: no timestamp column {given!r}: its columns are {names}")
        return given
    found = next((n for n in TIME_COLUMNS if n in names), None)
    if found is None:
        raise LogError(f"{path}: no timestamp column (looked for {', '.join(TIME_COLUMNS)}): name it with --time; its "
                       f"columns are {names}")
    return found


def _episode(path: Path, episode: int | None, rows: np.ndarray, table: Mapping[str, np.ndarray | None],
             time_name: str, frames: np.ndarray | None = None, time_scale: float = 1.0) -> Episode:
    """One episode's columns as float64, with every cell checked (``None`` entries of a column are empty cells), its
    stamps in s (``time_scale`` s per unit of the column)."""
    def where(i: int, column: str) -> str:
        return place(path, int(rows[i]), episode, int(frames[i]) if frames is not None else i, column)

    columns = {}
    for name, values in table.items():
        values = np.asarray(values)
        if values.dtype == object:  # an empty cell (null) among numbers
            empty = np.array([v is None for v in values])
            if empty.any():
                raise LogError(f"{where(int(np.argmax(empty)), name)}: the cell is empty")
            try:
                values = values.astype(np.float64)
            except (TypeError, ValueError):
                raise LogError(f"{path}: column {name!r} is not numeric") from None
        if not np.issubdtype(values.dtype, np.number) and values.dtype != bool:
            raise LogError(f"{path}: column {name!r} is not numeric (it holds {values.dtype})")
        values = values.astype(np.float64)
        bad = ~np.isfinite(values)
        if bad.any():
            i = int(np.argmax(bad))
            raise LogError(f"{where(i, name)}: the cell holds {values[i]}: every value must be a finite number")
        columns[name] = values
    t = columns.pop(time_name)
    t = t if time_scale == 1.0 else t * time_scale
    steps = np.diff(t)
    if (steps <= 0).any():
        i = int(np.argmax(steps <= 0)) + 1
        how = "repeats" if steps[i - 1] == 0 else "goes backwards"
        raise LogError(f"{where(i, time_name)}: the timestamp {how} ({float(t[i - 1])!r} s, then {float(t[i])!r} s): "
                       f"timestamps must increase")
    return Episode(episode=episode, rows=rows, time=t, columns=columns)


def _arrow_columns(path: Path, table) -> dict[str, np.ndarray]:
    """A pyarrow table's columns as numpy arrays: an empty cell is None (object dtype), a number a number.

    Raises:
        LogError: two columns of one name (the file and the name).
    """
    seen = set()
    for name in table.column_names:
        if name in seen:
            raise LogError(f"{path}: two columns are named {name!r}: each signal needs a name of its own")
        seen.add(name)
    out = {}
    for name in table.column_names:
        column = table.column(name)
        if column.null_count:
            out[name] = np.array(column.to_pylist(), dtype=object)
        else:
            out[name] = column.to_numpy(zero_copy_only=False)
    return out


def _csv(path: Path) -> dict[str, np.ndarray]:
    import pyarrow as pa
    import pyarrow.csv as csv

    try:
        # Only an empty cell is missing: "nan" is a value (refused as not finite), not a null as Arrow reads it.
        table = csv.read_csv(path, convert_options=csv.ConvertOptions(null_values=[""]))
    except (pa.ArrowInvalid, pa.ArrowTypeError) as err:
        raise LogError(f"{path}: cannot read it as CSV: {' '.join(str(err).split())}") from None
    return _arrow_columns(path, table)


def _parquet(path: Path) -> dict[str, np.ndarray]:
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as err:
        raise LogError(f"{path}: cannot read it as Parquet: {' '.join(str(err).split())}") from None
    return _arrow_columns(path, table)


def _npz(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as z:
            table = {name: np.asarray(z[name]) for name in z.files}
    except (ValueError, OSError) as err:
        raise LogError(f"{path}: cannot read it as .npz: {' '.join(str(err).split())}") from None
    lengths = {name: a.shape for name, a in table.items()}
    if any(len(s) != 1 for s in lengths.values()) or len({s[0] for s in lengths.values()}) > 1:
        raise LogError(f"{path}: every array of a log must be one column of the same length, got shapes {lengths}")
    return table


def _feature_names(path: Path, feature: str, spec: Mapping) -> list[str]:
    names = spec.get("names")
    if isinstance(names, Mapping):  # some LeRobot writers nest them: {"motors": [...]}
        names = next(iter(names.values()), None)
    width = int(spec.get("shape", [1])[0])
    if not names or len(names) != width:
        raise LogError(f"{path}/meta/info.json: feature {feature!r} needs a name per column ({width}), got {names}")
    return [str(n) for n in names]


def _lerobot_features(path: Path) -> tuple[Path, list[str], dict[str, list[str]], dict[str, str]]:
    """(info.json, the signal features it has, each one's column names, the columns' units) of a LeRobot folder."""
    info_path = path / "meta" / "info.json"
    if not info_path.is_file():
        raise LogError(f"{path}: a LeRobot dataset folder needs meta/info.json, and it has none")
    try:
        info = json.loads(info_path.read_text())
        features = info["features"]
    except (json.JSONDecodeError, KeyError, TypeError) as err:
        raise LogError(f"{info_path}: not a LeRobot info.json ({type(err).__name__}: {err})") from None
    signals = [f for f in LEROBOT_SIGNALS if f in features]
    if not signals:
        raise LogError(f"{info_path}: no {' or '.join(LEROBOT_SIGNALS)} feature: nothing to import")
    names, units = {}, {}
    for feature in signals:
        names[feature] = _feature_names(path, feature, features[feature])
        for n, u in zip(names[feature], features[feature].get("units") or [], strict=False):
            units[n] = str(u)
    flat = [n for f in signals for n in names[f]]
    if len(set(flat)) != len(flat) or "timestamp" in flat:
        raise LogError(f"{info_path}: the columns of {', '.join(signals)} must have distinct names, got {flat}")
    return info_path, signals, names, units


def _lerobot_columns(path: Path, table, signals: list[str], names: dict[str, list[str]]) -> dict[str, np.ndarray]:
    """The frames' timestamp and every signal's columns by name (object arrays where a value is missing)."""
    import pyarrow as pa

    columns: dict[str, np.ndarray] = {"timestamp": np.asarray(table.column("timestamp").to_pylist(), dtype=object)
                                      if table.column("timestamp").null_count
                                      else table.column("timestamp").to_numpy(zero_copy_only=False)}
    for feature in signals:
        column = table.column(feature)
        if len(names[feature]) == 1 and not pa.types.is_list(column.type) \
                and not pa.types.is_fixed_size_list(column.type):
            values = _arrow_columns(path, pa.table({feature: column}))[feature][:, None]
        else:
            values = np.array([v if v is not None else [None] * len(names[feature]) for v in column.to_pylist()],
                              dtype=object)
        for k, n in enumerate(names[feature]):
            v = values[:, k]
            columns[n] = v if any(x is None for x in v) else v.astype(np.float64)
    return columns


def _lerobot(path: Path) -> Log:
    import pyarrow as pa
    import pyarrow.parquet as pq

    info_path, signals, names, units = _lerobot_features(path)
    flat = [n for f in signals for n in names[f]]
    files = sorted((path / "data").glob("**/*.parquet"))
    if not files:
        raise LogError(f"{path}: a LeRobot folder holds its frames in data/**/*.parquet, and it has none")
    try:
        table = pa.concat_tables([pq.read_table(f, columns=[*signals, "timestamp", "episode_index", "frame_index"])
                                  for f in files])
    except (pa.ArrowInvalid, OSError, KeyError) as err:
        raise LogError(f"{path}: cannot read its frames: {' '.join(str(err).split())}") from None
    if table.num_rows == 0:
        raise LogError(f"{path}: the dataset holds no frames")
    rows = np.arange(1, table.num_rows + 1)
    episode_index = table.column("episode_index").to_numpy(zero_copy_only=False)
    frame_index = table.column("frame_index").to_numpy(zero_copy_only=False)
    columns = _lerobot_columns(path, table, signals, names)
    episodes = []
    for e in dict.fromkeys(episode_index.tolist()):
        at = np.flatnonzero(episode_index == e)
        at = at[np.argsort(frame_index[at], kind="stable")]
        episodes.append(_episode(path, int(e), rows[at], {k: v[at] for k, v in columns.items()}, "timestamp",
                                 frames=frame_index[at]))
    digests = {str(f.relative_to(path)): sha256(f) for f in [info_path, *files]}
    import hashlib

    whole = hashlib.sha256("".join(f"{k}:{v}\n" for k, v in sorted(digests.items())).encode()).hexdigest()
    return Log(path=path, format="lerobot", sha256=whole, time_column="timestamp", columns=tuple(flat), units=units,
               episodes=tuple(episodes), files=digests)
