"""A real finger's logs as an observation-only dataset: mapped to an MJCF's joints and actuators, resampled to one
rate, cut into trajectories, assigned to splits, and written as the schema every stage reads, with ``truth: none``.

The steps, each a small function with its own one-line refusal:

- **Mapping** (``mapping``): a log's columns map to the model's joints (encoder angles) and actuators (commands) by
  name, unless ``--map TARGET=COLUMN`` says otherwise. Every joint or actuator without a column and every column
  that maps to nothing (and is not ``--ignore``'d) are named together in one line.
- **Units** (``to_model_units``): a hinge's angles are in rad unless the source says otherwise (a LeRobot
  feature's ``units``) or ``--units deg`` does (for every angle, or ``--units JOINT=deg`` per joint). An angle
  beyond its joint's range by more than a turn cannot be in rad: refused, with ``--units deg`` suggested.
  Commands are taken in the model's units (a tendon motor's tension in N).
- **Time** (``resample``): the record interval is ``1 / --rate``, by default the median interval of every log,
  rounded to a whole number of the model's timesteps (each record is that many MuJoCo steps). A log is split where
  its stamps are more than ``--max-gap`` apart (default ``GAP_RECORDS`` record intervals); each stretch is
  resampled onto a grid from its first stamp: the angles by linear interpolation between the two samples around
  each grid time, the commands held from the last sample at or before it (a command holds until the next, as the
  simulator holds a control to the next record). A grid time within ``SNAP`` of an interval of a sample takes that
  sample as it is, so that logs stamped on the grid come back bit for bit.
- **Trajectories** (``cut``): the schema stores trajectories of one length: each stretch is cut into as many whole
  trajectories of ``--seconds`` as it holds (default: the shortest stretch of at least ``--min-seconds``), in
  order, each starting on the record where the last one ended; what is left over, and stretches shorter than
  ``--min-seconds``, are dropped, and the provenance counts them. Several files, and a LeRobot folder's episodes,
  give trajectories in the order given.
- **Splits** (``assign``): trajectories listed with ``--split SPLIT=I,J,...`` go there; the rest are shuffled with
  ``--seed`` and dealt to train, val, test and test_ood by ``SPLIT_FRACTIONS`` (each held-out split at least one).
  Only the user knows which logs are out of distribution: a shuffled test_ood is another in-distribution test.

The file holds, per split, ``time``, ``q_obs`` (every joint, rad), ``q_obs_ind`` (the independent joints, where the
model has joint equalities), ``ctrl_obs`` and ``excitation`` (each trajectory's source: file, episode, start);
at the root, the MJCF text as the user wrote it (its comments kept, for sysid's fitted.xml), and the provenance:
each source's sha256, the mapping, the units, the resampling and the trajectories dropped.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import mujoco
import numpy as np

from pipeline.data import sensors
from pipeline.data.dataset import TRUTH_NONE
from pipeline.data.logs import Episode, Log, LogError, log_sources, read_log
from pipeline.data.schema import CTRL_OBS, Q_OBS, Q_OBS_IND
from pipeline.data.writer import Header, Writer, check_output, text_sha256
from pipeline.options import option
from pipeline.sim import constraints
from pipeline.sim.models import Model, actuator_names, check_supported, joint_names
from pipeline.sim.plan import SPLITS

GAP_RECORDS = 5  # a gap of more than this many record intervals ends a stretch (a logger's dropped samples)
SNAP = 1e-6  # of a record interval: a grid time this close to a stamp takes that sample exactly
MIN_SECONDS = 1.0  # shorter stretches are dropped: the observed-prefix start (0.5 s) and a rollout need more
SPLIT_FRACTIONS = (0.6, 0.15, 0.15, 0.1)  # train, val, test, test_ood of the trajectories not listed
ANGLE_UNITS = {"rad": 1.0, "deg": math.pi / 180.0}
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}  # the timestamps' unit, in s
RECORDED_NOISE = "recorded: the sensors' own noise, unknown to the file (evaluate estimates it)"
MAX_INTERVAL_S = 0.2  # a median stamp interval this long (5 Hz) or longer: stamps in other units than s (ms, us)
KIND = "logged"  # every imported trajectory's excitation kind: what drove it is the user's, not the simulator's


def _assignment(text: str) -> tuple[str, str]:
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    name, value = text.split("=", 1)
    return name.strip(), value.strip()


def mapping_text(text: str) -> tuple[tuple[str, str], ...]:
    """``TARGET=COLUMN,TARGET=COLUMN,...`` (``--map``)."""
    return tuple(_assignment(item) for item in text.split(",") if item.strip())


def units_text(text: str) -> tuple[tuple[str, str], ...]:
    """``deg`` (every angle), or ``JOINT=deg,JOINT=rad,...`` (``--units``)."""
    return tuple(("*", item.strip()) if "=" not in item else _assignment(item) for item in text.split(",")
                 if item.strip())


def split_text(text: str) -> tuple[tuple[str, tuple[int, ...]]]:
    """``SPLIT=I,J,...`` (``--split``): one split's trajectories."""
    name, value = _assignment(text)
    try:
        return ((name, tuple(int(x) for x in value.split(",") if x.strip())),)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected SPLIT=I,J,... with trajectory indices, got {text!r}") from None


@dataclasses.dataclass(frozen=True)
class ImportConfig:
    """How logs become a dataset (recorded in the file as ``config``); every field a flag of ``pipeline import``."""

    # (target, column) pairs: a joint's or an actuator's column where it is not named as the target.
    mapping: tuple[tuple[str, str], ...] = option(
        (), help="JOINT=COLUMN,ACTUATOR=COLUMN,...: columns not named as their joint or actuator (default: none)",
        flag="map", parse=mapping_text, repeat=True)
    # (joint or column, unit) pairs, * for every angle.
    units: tuple[tuple[str, str], ...] = option(
        (), help="deg or rad for every angle column, or JOINT=deg,... per joint (default: what the source states, "
                 "else rad)", parse=units_text, repeat=True)
    ignore: tuple[str, ...] = option((), help="columns that map to nothing on purpose, comma-separated (default: "
                                              "none)")
    time_column: str | None = option(None, help="the timestamps' column (default: timestamp, time or t)", flag="time")
    time_unit: str = option("s", help="the timestamps' unit", choices=tuple(TIME_UNITS))
    rate: float | None = option(None, help="records per second (default: the median interval, rounded to whole "
                                           "timesteps of the model)")
    max_gap: float | None = option(None, help=f"s between stamps that ends a trajectory (default: {GAP_RECORDS} "
                                              f"record intervals)")
    seconds: float | None = option(None, help="each trajectory's length in s (default: the shortest stretch's)")
    min_seconds: float = option(MIN_SECONDS, help="stretches shorter than this (s) are dropped")
    # (split, trajectory indices) placed by hand.
    splits: tuple[tuple[str, tuple[int, ...]], ...] = option(
        (), help="SPLIT=I,J,...: put these trajectories (numbered in the order imported) in SPLIT; the rest are "
                 f"shuffled with --seed and dealt train, val, test, test_ood by {SPLIT_FRACTIONS} (default: none)",
        flag="split", parse=split_text, repeat=True)
    seed: int = option(0, help="of the shuffle that deals the trajectories to splits")

    def __post_init__(self) -> None:
        for name in ("rate", "max_gap", "seconds"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value}")
        if not self.min_seconds >= 0:
            raise ValueError(f"min_seconds must be >= 0, got {self.min_seconds}")
        if self.time_unit not in TIME_UNITS:
            raise ValueError(f"time_unit must be one of {', '.join(TIME_UNITS)}, got {self.time_unit!r}")
        bad = [u for _, u in self.units if u not in ANGLE_UNITS]
        if bad:
            raise ValueError(f"units must be among {', '.join(ANGLE_UNITS)}, got {bad}")
        unknown = [s for s, _ in self.splits if s not in SPLITS]
        if unknown:
            raise ValueError(f"unknown split(s) {unknown}: expected among {', '.join(SPLITS)}")
        listed = [i for _, idx in self.splits for i in idx]
        if len(set(listed)) != len(listed) or any(i < 0 for i in listed):
            raise ValueError(f"a trajectory is listed in two splits, or below 0: {dict(self.splits)}")

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True)


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """One imported trajectory: (T, nq) angles in rad and (T, nu) commands on the record grid, and its source."""

    q: np.ndarray
    ctrl: np.ndarray
    source: dict


@dataclasses.dataclass(frozen=True)
class Imported:
    """What ``import_logs`` wrote: the file, its splits' sizes and the provenance it records."""

    path: Path
    splits: dict[str, int]
    records: int
    dt: float
    provenance: dict

    def summary(self) -> str:
        sizes = ", ".join(f"{s} {n}" for s, n in self.splits.items())
        dropped = self.provenance["resampling"]["dropped_records"]
        return (f"{sizes} trajectories x {self.records} records at {1 / self.dt:g} Hz (truth: none); "
                f"{dropped} records dropped at stretch ends")


# ----------------------------------------------------------------------------- mapping and units


def mapping(mj: mujoco.MjModel, log: Log, cfg: ImportConfig) -> tuple[dict[str, str], dict[str, str]]:
    """({joint: column}, {actuator: column}) of one log.

    Raises:
        LogError: a ``--map`` target that is no joint or actuator, or a column the log lacks; joints or actuators
            without a column and columns that map to nothing, all named in one line.
    """
    joints, actuators = joint_names(mj), actuator_names(mj)
    given = dict(cfg.mapping)
    unknown = [t for t in given if t not in joints and t not in actuators]
    if unknown:
        raise LogError(f"--map names {unknown}, which are no joints or actuators of the model: its joints are "
                       f"{joints}, its actuators {actuators}")
    absent = [c for c in given.values() if c not in log.columns]
    if absent:
        raise LogError(f"{log.path}: --map names column(s) {absent} it does not have: its columns are "
                       f"{list(log.columns)}")
    column = {t: given.get(t, t) for t in [*joints, *actuators]}
    lacking = [t for t, c in column.items() if c not in log.columns]
    used = set(column.values())
    unmapped = [c for c in log.columns if c not in used and c not in cfg.ignore]
    if lacking or unmapped:
        parts = []
        missing_joints = [t for t in lacking if t in joints]
        missing_actuators = [t for t in lacking if t in actuators]
        if missing_joints:
            parts.append(f"no column for joint(s) {missing_joints}")
        if missing_actuators:
            parts.append(f"no column for actuator(s) {missing_actuators}")
        if unmapped:
            parts.append(f"column(s) {unmapped} map to nothing")
        raise LogError(f"{log.path}: {'; '.join(parts)}: name them with --map TARGET=COLUMN or leave columns out "
                       f"with --ignore COLUMN (columns: {list(log.columns)})")
    return {j: column[j] for j in joints}, {a: column[a] for a in actuators}


def joint_units(mj: mujoco.MjModel, log: Log, joints: Mapping[str, str], cfg: ImportConfig) -> dict[str, str]:
    """Each joint's angle unit: ``--units`` for it (by joint or column name) or for every angle, else what the
    source says, else rad (m for a slide, whose unit is not converted).

    Raises:
        LogError: a ``--units`` name that is no joint or column, degrees given for a slide joint, or a unit the
            source states that is no angle unit.
    """
    given = dict(cfg.units)
    names = set(joints) | set(joints.values())
    stray = [k for k in given if k != "*" and k not in names]
    if stray:
        raise LogError(f"--units names {stray}, which are no joints or their columns: {sorted(names)}")
    out = {}
    for j, (name, column) in enumerate(joints.items()):
        slide = int(mj.jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_SLIDE)
        unit = given.get(name, given.get(column, given.get("*", log.units.get(column, "m" if slide else "rad"))))
        if slide:
            if unit != "m":
                raise LogError(f"{log.path}: joint {name!r} slides: its column {column!r} is in m, not {unit}")
        elif unit not in ANGLE_UNITS:
            raise LogError(f"{log.path}: column {column!r} is stated in {unit!r}: an angle is in rad or deg "
                           f"(--units {name}=deg)")
        out[name] = unit
    return out


def to_model_units(mj: mujoco.MjModel, log: Log, episode: Episode, joints: Mapping[str, str],
                   units: Mapping[str, str]) -> np.ndarray:
    """(T, nq) the episode's angles in the model's units, checked against each limited joint's range.

    Raises:
        LogError: an angle beyond its joint's range by more than a turn (in rad, ``--units deg`` is suggested).
    """
    q = np.empty((len(episode.time), len(joints)))
    for j, (name, column) in enumerate(joints.items()):
        q[:, j] = episode.columns[column] * ANGLE_UNITS.get(units[name], 1.0)
        if not mj.jnt_limited[j] or units[name] == "m":
            continue
        lo, hi = mj.jnt_range[j]
        beyond = np.maximum(lo - q[:, j], q[:, j] - hi)
        if (beyond > 2 * math.pi).any():
            i = int(np.argmax(beyond))
            hint = ": are they degrees? (--units deg)" if units[name] == "rad" else ""
            raise LogError(f"{log.where(episode, i, column)}: {episode.columns[column][i]:g} {units[name]} is beyond "
                           f"joint {name}'s range [{lo:g}, {hi:g}] rad by more than a turn{hint}")
    return q


# ----------------------------------------------------------------------------- time


def record_interval(mj: mujoco.MjModel, logs: Sequence[Log], rate: float | None) -> tuple[float, int]:
    """(record interval in s, MuJoCo steps per record): ``1 / rate``, or the median interval of every log's
    stamps rounded to whole timesteps.

    Raises:
        LogError: a rate whose interval is not a whole number of the model's timesteps, or logs of one sample.
    """
    step = float(mj.opt.timestep)
    if rate is not None:
        every = round(1.0 / rate / step)
        if every < 1 or not math.isclose(every * step, 1.0 / rate, rel_tol=1e-9):
            raise LogError(f"--rate {rate:g} Hz gives records every {1 / rate:g} s, not a whole number of the model's "
                           f"{step:g} s timestep: choose a rate of 1 / (k x {step:g} s)")
        return every * step, every
    intervals = np.concatenate([np.diff(e.time) for log in logs for e in log.episodes])
    if intervals.size == 0:
        raise LogError(f"{logs[0].path}: one sample per episode gives no interval: give --rate")
    median = float(np.median(intervals))
    if median >= MAX_INTERVAL_S:
        raise LogError(f"the median interval between the logs' stamps is {median:g} s, which no encoder log has: "
                       f"timestamps in ms or us? give their unit: --time-unit ms")
    every = max(1, round(median / step))
    return every * step, every


def stretches(episode: Episode, max_gap: float) -> list[slice]:
    """The episode's samples between gaps longer than ``max_gap`` s, as slices, in order."""
    cuts = np.flatnonzero(np.diff(episode.time) > max_gap) + 1
    bounds = [0, *cuts.tolist(), len(episode.time)]
    return [slice(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


def resample(t: np.ndarray, q: np.ndarray, u: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(grid times, angles, commands) on the grid ``t[0] + k dt`` up to the last stamp: angles linearly
    interpolated, commands held from the last sample at or before each grid time (module docstring).

    Args:
        t: (S,) increasing stamps (s); q: (S, nq) angles; u: (S, nu) commands.
        dt: the record interval (s).
    """
    count = int(math.floor((t[-1] - t[0]) / dt + SNAP)) + 1
    grid = t[0] + dt * np.arange(count)
    tol = SNAP * dt
    right = np.clip(np.searchsorted(t, grid, side="right"), 1, len(t))  # first stamp after each grid time
    left = right - 1
    exact_left = np.abs(t[left] - grid) <= tol
    nxt = np.minimum(right, len(t) - 1)
    exact_right = (np.abs(t[nxt] - grid) <= tol) & (nxt != left)
    left = np.where(exact_right, nxt, left)
    exact = exact_left | exact_right
    span = t[nxt] - t[left]
    w = np.where(exact | (span <= 0), 0.0, (grid - t[left]) / np.where(span > 0, span, 1.0))[:, None]
    q_grid = np.where(exact[:, None], q[left], (1.0 - w) * q[left] + w * q[nxt])
    return grid, q_grid, u[left]


# ----------------------------------------------------------------------------- trajectories and splits


def cut(pieces: Sequence[tuple[np.ndarray, np.ndarray, dict]], dt: float, seconds: float | None,
        min_seconds: float) -> tuple[list[Trajectory], int, int]:
    """Stretches (q, ctrl, source) cut into trajectories of one length: (trajectories, records each, records
    dropped).

    Raises:
        LogError: no stretch as long as ``min_seconds`` or ``seconds``.
    """
    least = int(math.ceil(min_seconds / dt - SNAP)) + 1
    kept = [p for p in pieces if len(p[0]) >= least]
    if seconds is not None:
        records = int(round(seconds / dt)) + 1
    elif kept:
        records = min(len(p[0]) for p in kept)
    else:
        records = least
    longest = max((len(p[0]) for p in pieces), default=0)
    if not kept or records > longest:
        want = (records - 1) * dt if seconds is not None else min_seconds
        raise LogError(f"no stretch of the logs is {want:g} s long (the longest is {(longest - 1) * dt:g} s between "
                       f"gaps): lower --seconds or --min-seconds, or raise --max-gap")
    out, dropped = [], sum(len(p[0]) for p in pieces if len(p[0]) < least)
    step = records - 1  # one trajectory ends on the record the next starts from: a stretch's whole span is kept
    for q, u, source in kept:
        whole = (len(q) - 1) // step
        dropped += len(q) - (whole * step + 1)
        for k in range(whole):
            at = slice(k * step, k * step + records)
            start = source["start_s"] + k * step * dt
            out.append(Trajectory(q=q[at], ctrl=u[at], source={**source, "start_s": start}))
    return out, records, dropped


def assign(count: int, cfg: ImportConfig) -> dict[str, list[int]]:
    """Each split's trajectory indices: the listed ones where listed, the rest shuffled with the seed and dealt by
    ``SPLIT_FRACTIONS``.

    Raises:
        LogError: a listed index beyond the trajectories, too few trajectories for every split, or a split left
            empty.
    """
    listed = {s: list(idx) for s, idx in cfg.splits}
    beyond = [i for idx in listed.values() for i in idx if i >= count]
    if beyond:
        raise LogError(f"--split lists trajectories {beyond}, beyond the {count} the logs give (0..{count - 1})")
    rest = [i for i in range(count) if all(i not in idx for idx in listed.values())]
    order = np.random.default_rng(cfg.seed).permutation(len(rest))
    rest = [rest[k] for k in order]
    open_splits = [s for s in SPLITS if s not in listed]
    fractions = np.array([SPLIT_FRACTIONS[SPLITS.index(s)] for s in open_splits])
    counts = {}
    if open_splits:
        share = fractions / fractions.sum() * len(rest)
        for s, x in zip(open_splits, share, strict=True):
            counts[s] = int(math.floor(x)) if s == "train" else max(1, int(round(x)))
        counts[open_splits[0]] = len(rest) - sum(v for s, v in counts.items() if s != open_splits[0])
    out = {s: sorted(listed.get(s, [])) for s in SPLITS}
    at = 0
    for s in open_splits:
        take = max(0, counts[s])
        out[s] = sorted(rest[at : at + take])
        at += take
    empty = [s for s in SPLITS if not out[s]]
    if empty:
        raise LogError(f"the logs give {count} trajectories, too few for every split: {empty} would be empty (each of "
                       f"{', '.join(SPLITS)} needs one): record more, cut shorter ones with --seconds, or list them "
                       f"with --split")
    return out


# ----------------------------------------------------------------------------- the whole import


@dataclasses.dataclass(frozen=True)
class _Resampled:
    """Every log's trajectories on one grid, with what the file's provenance says of them."""

    trajectories: list[Trajectory]
    dt: float
    every: int
    provenance: dict


def _trajectories(mj: mujoco.MjModel, logs: Sequence[Log], cfg: ImportConfig) -> _Resampled:
    dt, every = record_interval(mj, logs, cfg.rate)
    max_gap = cfg.max_gap if cfg.max_gap is not None else GAP_RECORDS * dt
    pieces, sources = [], []
    for log in logs:
        joints, actuators = mapping(mj, log, cfg)
        units = joint_units(mj, log, joints, cfg)
        for episode in log.episodes:
            q = to_model_units(mj, log, episode, joints, units)
            u = np.stack([episode.columns[c] for c in actuators.values()], axis=-1) if actuators \
                else np.zeros((len(q), 0))
            for k, at in enumerate(stretches(episode, max_gap)):
                if at.stop - at.start < 2:
                    pieces.append((q[at], u[at], {}))  # a lone sample: dropped by cut
                    continue
                _, qg, ug = resample(episode.time[at], q[at], u[at], dt)
                pieces.append((qg, ug, {"kind": KIND, "source": str(log.path), "episode": episode.episode,
                                        "stretch": k, "start_s": float(episode.time[at][0]),
                                        "first_row": int(episode.rows[at][0])}))
        sources.append({"path": str(log.path), "format": log.format, "sha256": log.sha256, "files": dict(log.files),
                        "time_column": log.time_column, "episodes": len(log.episodes),
                        "rows": int(sum(len(e.time) for e in log.episodes)), "mapping": {**joints, **actuators},
                        "units": units})
    trajectories, records, dropped = cut(pieces, dt, cfg.seconds, cfg.min_seconds)
    resampling = {"record_dt": dt, "rate_hz": 1.0 / dt, "record_every": every, "max_gap_s": max_gap,
                  "trajectory_s": (records - 1) * dt, "records": records, "min_seconds": cfg.min_seconds,
                  "dropped_records": dropped, "snap": SNAP,
                  "method": "angles: linear interpolation onto t0 + k dt from each stretch's first stamp; commands: "
                            "held from the last sample at or before each grid time; a stamp within snap x dt of a "
                            "grid time is taken as it is"}
    return _Resampled(trajectories, dt, every, {"sources": sources, "resampling": resampling})


def import_logs(model: Model, sources: Sequence[Path], out: Path, cfg: ImportConfig = ImportConfig(), *,
                overwrite: bool = False) -> Imported:
    """Imports logs for a model into an observation-only dataset, atomically (module docstring).

    Args:
        model: the MJCF the logs were recorded on (``pipeline.sim.models.load``); its text is stored as written.
        sources: ``.csv``, ``.parquet``, ``.npz`` files, folders of them and LeRobot folders, in order
            (``logs.log_sources``).
        out: the ``.h5`` file.
        cfg: mapping, units, time, trajectories and splits.
        overwrite: replace an existing ``out``.

    Raises:
        LogError: bad logs (named by file, row and column), a mapping that leaves a joint, actuator or column out,
            implausible units, too few trajectories; nothing is written.
        ModelError: a free or ball joint.
        DatasetError: an ``out`` that exists without ``overwrite`` or cannot be written.
    """
    check_supported(model.mj, model.name)
    out = check_output(Path(out), overwrite=overwrite)
    if not sources:
        raise LogError("no logs given: --from FILE_OR_FOLDER (repeat for several)")
    mj = model.mj
    logs = [read_log(s, time_column=cfg.time_column, time_scale=TIME_UNITS[cfg.time_unit])
            for s in log_sources(sources)]
    done = _trajectories(mj, logs, cfg)
    splits = assign(len(done.trajectories), cfg)
    xml = Path(model.path).read_text()  # as the user wrote it: sysid's fitted.xml keeps its layout and comments
    provenance = {**done.provenance, "model": {"path": str(model.path), "name": model.name, "sha256": text_sha256(xml)},
                  "splits": splits}
    _write(out, model, xml, cfg, done, splits, provenance, overwrite=overwrite)
    return Imported(path=out, splits={s: len(v) for s, v in splits.items()},
                    records=provenance["resampling"]["records"], dt=done.dt, provenance=provenance)


def _write(out: Path, model: Model, xml: str, cfg: ImportConfig, done: _Resampled, splits: Mapping[str, list[int]],
           provenance: dict, *, overwrite: bool) -> None:
    """The observations through the one writer (``pipeline.data.writer``), a trajectory at a time."""
    mj, trajectories = model.mj, done.trajectories
    red = constraints.reduction(mj)
    recorded = {key: {"observation_of": of, "noise_model": RECORDED_NOISE} for key, of in sensors.OBSERVATIONS.items()}
    header = Header(model_name=model.name, model_xml=xml, mj=mj, record_every=done.every, seed=cfg.seed,
                    config=cfg.to_json(), excitation={s: [{**trajectories[i].source, "index": i} for i in indices]
                                                      for s, indices in splits.items()},
                    records={s: len(trajectories[indices[0]].q) for s, indices in splits.items()}, truth=TRUTH_NONE,
                    provenance=provenance, attributes=recorded)
    with Writer(out, header, overwrite=overwrite) as w:
        for split, indices in splits.items():
            for k, i in enumerate(indices):
                q = trajectories[i].q[None]
                arrays = {Q_OBS: q, CTRL_OBS: trajectories[i].ctrl[None]}
                if not red.is_trivial:
                    arrays[Q_OBS_IND] = q[..., mj.jnt_qposadr[red.independent]]
                w.put(split, k, k + 1, arrays)
