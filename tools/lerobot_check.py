"""Checks an export against the real LeRobot: ``make lerobot-check`` runs it in ``.venv-lerobot``.

    HF_HUB_OFFLINE=1 .venv-lerobot/bin/python tools/lerobot_check.py DIR

``DIR`` is a folder written by ``python -m pipeline export --format lerobot``. LeRobot (0.4.4, the
newest for Python 3.11) loads it, its frames are compared with the parquet files, its QUANTILES
normalizer is compared with numpy on ``stats.json``, its own statistics code is run on every episode
and compared with the ``stats/<feature>/<stat>`` columns and ``stats.json``, ``split_dataset`` splits
it by the export's splits and each split's ``stats.json`` is checked against its frames, and the
dataset card is read with huggingface_hub. Each check prints ``ok`` or ``FAIL`` with the reason; the
exit status is 1 if any failed. Not collected by pytest (this project's ``.venv`` has no lerobot).
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

REPO_ID = "local/tendon-finger-check"
QUANTILE_KEYS = ("q01", "q10", "q50", "q90", "q99")
BINS = 5000  # RunningQuantileStats' default num_quantile_bins


class CheckFailed(AssertionError):
    """A check's one-line reason."""


def expect(ok: bool, message: str) -> None:
    if not ok:
        raise CheckFailed(message)


def expect_close(name: str, got, want, *, rtol: float = 0.0, atol=0.0) -> None:
    got, want = np.asarray(got, dtype=np.float64), np.asarray(want, dtype=np.float64)
    expect(got.shape == want.shape, f"{name}: shape {got.shape}, expected {want.shape}")
    bad = np.abs(got - want) > atol + rtol * np.abs(want)
    if bad.any():
        i = np.flatnonzero(bad.ravel())[0]
        raise CheckFailed(f"{name}: {int(bad.sum())} of {bad.size} values off, first at {i}: "
                          f"{got.ravel()[i]!r} vs {want.ravel()[i]!r}")


def frames(root: Path) -> dict[str, np.ndarray]:
    """Every column of the folder's data files in its stored dtype: (frames, width) or (frames,)."""
    table = pq.read_table(sorted((root / "data").glob("chunk-*/file-*.parquet")))
    out = {}
    for name in table.column_names:
        column = table.column(name).combine_chunks()
        if hasattr(column, "flatten"):  # a fixed-size list: one row of `width` values per frame
            out[name] = column.flatten().to_numpy().reshape(len(column), -1)
        else:
            out[name] = column.to_numpy()
    return out


def episode_rows(root: Path) -> list[dict]:
    return pq.read_table(sorted((root / "meta/episodes").glob("chunk-*/file-*.parquet"))).to_pylist()


def numeric_features(info: dict) -> list[str]:
    return [k for k, f in info["features"].items() if f["dtype"] not in ("string", "image", "video")]


def bin_width(x: np.ndarray) -> np.ndarray:
    """The width of one of LeRobot's quantile bins for each column of x (its span over BINS)."""
    x = x.reshape(len(x), -1).astype(np.float64)
    return (x.max(0) - x.min(0) + 2e-10) / BINS


# ---------------------------------------------------------------- the checks


def check_loads(ctx: dict) -> str:
    ds, info = ctx["dataset"], ctx["info"]
    expect(ds.num_frames == info["total_frames"], f"num_frames {ds.num_frames}, info says {info['total_frames']}")
    expect(ds.num_episodes == info["total_episodes"],
           f"num_episodes {ds.num_episodes}, info says {info['total_episodes']}")
    expect(ds.fps == info["fps"], f"fps {ds.fps}, info says {info['fps']}")
    missing = set(QUANTILE_KEYS) - set(ds.meta.stats["observation.state"])
    expect(not missing, f"meta.stats lacks {sorted(missing)}")
    return f"{ds.num_episodes} episodes, {ds.num_frames} frames at {ds.fps} fps"


def check_frames(ctx: dict) -> str:
    ds, table = ctx["dataset"], ctx["frames"]
    keys = [k for k in numeric_features(ctx["info"])]
    got = {k: [] for k in keys}
    for i in range(ds.num_frames):
        item = ds[i]
        for k in keys:
            got[k].append(item[k].numpy())
    narrowed = []
    for k in keys:
        want = table[k]
        have = np.array(got[k]).reshape(want.shape)
        # LeRobot hands float64 columns out as float32 (hf_transform_to_torch: torch.tensor of lists).
        if want.dtype == np.float64 and have.dtype == np.float32:
            narrowed.append(k)
            want = want.astype(np.float32)
        expect(have.dtype == want.dtype, f"{k}: LeRobotDataset gives {have.dtype}, the parquet holds {want.dtype}")
        expect(np.array_equal(have, want), f"{k}: LeRobotDataset's frames differ from the parquet's")
    note = f" (float64 read as float32: {', '.join(narrowed)})" if narrowed else ""
    return f"every frame of {len(keys)} features equal to the parquet{note}"


def check_episode_stats_are_lerobots(ctx: dict) -> str:
    """Each episode's stats columns against LeRobot's own compute_episode_stats on its frames."""
    from lerobot.datasets.compute_stats import compute_episode_stats

    info, table, rows = ctx["info"], ctx["frames"], ctx["episodes"]
    keys = numeric_features(info)
    worst = 0.0
    for row in rows:
        span = slice(row["dataset_from_index"], row["dataset_to_index"])
        for key in keys:
            column = f"stats/{key}/q01"
            expect(column in row, f"meta/episodes lacks {column}")
        # The same steps in float64 (the precision of these columns) must give the same numbers.
        exact = compute_episode_stats({k: table[k][span].astype(np.float64) for k in keys}, info["features"])
        # As LeRobot's writer would have them: the stored dtype (float32 accumulates in float32).
        stored = compute_episode_stats({k: table[k][span] for k in keys}, info["features"])
        for key in keys:
            mine = {stat: np.asarray(row[f"stats/{key}/{stat}"]) for stat in ("min", "max", "count", "mean", "std",
                                                                                *QUANTILE_KEYS)}
            name = f"episode {row['episode_index']} {key}"
            x = table[key][span].reshape(span.stop - span.start, -1).astype(np.float64)
            scale = np.abs(x).max(0)
            for stat in ("min", "max", "count"):
                expect(np.array_equal(mine[stat], exact[key][stat]), f"{name} {stat}: {mine[stat]} vs LeRobot's "
                       f"{exact[key][stat]}")
            expect_close(f"{name} mean", mine["mean"], exact[key]["mean"], atol=1e-12 * scale)
            # LeRobot's std is sqrt(E[x^2] - mean^2): exact only to float64 rounding of E[x^2].
            expect_close(f"{name} std", mine["std"], exact[key]["std"],
                         atol=1e-12 * scale**2 / np.maximum(exact[key]["std"], 1e-300) + 1e-12 * scale)
            width = bin_width(x)
            for q in QUANTILE_KEYS:
                expect_close(f"{name} {q}", mine[q], exact[key][q], atol=1e-12 * scale)
                # Another dtype moves the bin edges by rounding: both estimates stay within one bin
                # of the same order statistic, so within two bins of each other.
                expect_close(f"{name} {q} (stored dtype)", mine[q], stored[key][q], atol=2 * width)
                worst = max(worst, float((np.abs(mine[q] - stored[key][q]) / width).max()))
    return (f"{len(rows)} episodes x {len(keys)} features as LeRobot computes them; from the stored dtype, "
            f"its quantiles within {worst:.3g} bin widths of these")


def check_stats_json_is_lerobots_aggregate(ctx: dict) -> str:
    """stats.json against LeRobot's aggregate_stats of the episodes' columns, one-shot (as split_dataset
    and aggregate_datasets do) and episode by episode (as its writer's save_episode does)."""
    from lerobot.datasets.compute_stats import aggregate_stats

    keys = numeric_features(ctx["info"])
    per_episode = [{k: {stat: np.asarray(row[f"stats/{k}/{stat}"])
                        for stat in ("min", "max", "mean", "std", "count", *QUANTILE_KEYS)} for k in keys}
                   for row in ctx["episodes"]]
    once = aggregate_stats(per_episode)
    running = functools.reduce(lambda total, e: aggregate_stats([total, e]), per_episode)
    stats = ctx["stats"]
    for key in keys:
        scale = np.abs(ctx["frames"][key].reshape(len(ctx["frames"][key]), -1)).max(0).astype(np.float64)
        for label, merged in (("aggregate_stats", once), ("save_episode's running merge", running)):
            for stat in ("min", "max", "count"):
                expect(np.array_equal(np.asarray(stats[key][stat]), merged[key][stat]),
                       f"stats.json {key} {stat} differs from LeRobot's {label}")
            for stat in ("mean", "std", *QUANTILE_KEYS):
                expect_close(f"stats.json {key} {stat} vs {label}", stats[key][stat], merged[key][stat],
                             atol=1e-12 * scale)
    return f"{len(keys)} features equal to LeRobot's merge of the per-episode columns"


def check_quantiles_normalizer(ctx: dict) -> str:
    import torch
    from lerobot.configs.types import FeatureType, NormalizationMode
    from lerobot.datasets.utils import dataset_to_policy_features
    from lerobot.processor.converters import create_transition
    from lerobot.processor.core import TransitionKey
    from lerobot.processor.normalize_processor import NormalizerProcessorStep

    ds, stats, table = ctx["dataset"], ctx["stats"], ctx["frames"]
    features = dataset_to_policy_features(ds.meta.features)
    norm_map = {FeatureType.STATE: NormalizationMode.QUANTILES, FeatureType.ACTION: NormalizationMode.QUANTILES}
    eps = 1e-8  # NormalizerProcessorStep's default, used where q99 == q01
    step = NormalizerProcessorStep.from_lerobot_dataset(ds, features, norm_map, eps=eps)
    observation_keys = [k for k, f in features.items() if f.type == FeatureType.STATE]
    out = step(create_transition(observation={k: torch.from_numpy(table[k].copy()) for k in observation_keys},
                                 action=torch.from_numpy(table["action"].copy())))
    got = {**out[TransitionKey.OBSERVATION], "action": out[TransitionKey.ACTION]}
    inside = {}
    for key in [*observation_keys, "action"]:
        x = table[key].astype(np.float64)
        q01, q99 = np.asarray(stats[key]["q01"]), np.asarray(stats[key]["q99"])
        denom = np.where(q99 == q01, eps, q99 - q01)
        want = 2.0 * (x - q01) / denom - 1.0
        y = got[key].numpy()
        expect(y.dtype == table[key].dtype, f"{key}: normalized dtype {y.dtype}, the frames' {table[key].dtype}")
        # LeRobot computes in the frames' dtype: a few roundings of x, q01 and the quotient.
        rounding = float(np.finfo(y.dtype).eps)
        tol = 8 * rounding * (1.0 + (np.abs(x) + np.abs(q01) + np.abs(q99)) / np.abs(denom))
        expect_close(f"QUANTILES {key}", y, want, atol=tol)
        # Not a pass mark: q01 and q99 are averages of the episodes' quantiles (LeRobot's merge), so
        # where episodes differ they lie well inside the dataset's own 1 % and 99 % points.
        inside[key] = float(np.mean((y >= -1) & (y <= 1)))
    spread = ", ".join(f"{k} {v:.0%}" for k, v in inside.items())
    return f"{len(inside)} features normalized by LeRobot equal numpy's from stats.json; in [-1, 1]: {spread}"


def check_split_dataset(ctx: dict) -> str:
    from lerobot.datasets.dataset_tools import split_dataset

    ds, info = ctx["dataset"], ctx["info"]
    ranges = {name: range(*map(int, span.split(":"))) for name, span in info["splits"].items()}
    parts = split_dataset(ds, {name: list(r) for name, r in ranges.items()}, output_dir=ctx["work"] / "splits")
    # split_dataset renumbers episode_index, index and task_index but carries their per-episode stats
    # over from the source: only the other features' stats describe the split's own frames.
    renumbered = {"episode_index", "index", "task_index"}
    keys = [k for k in numeric_features(info) if k not in renumbered]
    total = 0
    for name, part in parts.items():
        root = Path(part.root)
        stats = json.loads((root / "meta/stats.json").read_text())
        expect(bool(stats), f"split {name}: stats.json is empty")
        split_info = json.loads((root / "meta/info.json").read_text())
        lengths = [row["length"] for row in episode_rows(root)]
        expect(split_info["total_episodes"] == len(ranges[name]) == len(lengths),
               f"split {name}: {split_info['total_episodes']} episodes, expected {len(ranges[name])}")
        split_frames = frames(root)
        n = len(split_frames["index"])
        for key in keys:
            expect(key in stats, f"split {name}: stats.json lacks {key}")
            s = {stat: np.asarray(v) for stat, v in stats[key].items()}
            expect(set(QUANTILE_KEYS) <= set(s), f"split {name}: {key} lacks quantiles")
            expect(int(s["count"][0]) == n == sum(lengths) == split_info["total_frames"],
                   f"split {name} {key}: count {s['count']}, but {n} frames ({sum(lengths)} by episode lengths)")
            x = split_frames[key].reshape(n, -1)
            expect(np.array_equal(s["min"], x.min(0).astype(np.float64)), f"split {name} {key}: min differs")
            expect(np.array_equal(s["max"], x.max(0).astype(np.float64)), f"split {name} {key}: max differs")
            x = x.astype(np.float64)
            scale = np.abs(x).max(0)
            expect_close(f"split {name} {key} mean", s["mean"], x.mean(0), atol=1e-12 * scale)
            expect_close(f"split {name} {key} std", s["std"], x.std(0), rtol=1e-9, atol=1e-12 * scale)
        total += n
    expect(total == info["total_frames"], f"the splits hold {total} frames, the source {info['total_frames']}")
    return f"{len(parts)} splits ({', '.join(parts)}), counts add up to {total}, min/max/mean/std match their frames"


def check_card(ctx: dict) -> str:
    from huggingface_hub import DatasetCard

    root, info = ctx["root"], ctx["info"]
    path = root / "README.md"
    expect(path.is_file(), "README.md (the dataset card) is missing")
    card = DatasetCard.load(path)
    data = card.data.to_dict()
    expect(data.get("license"), "the card has no license")
    expect(data.get("task_categories") == ["robotics"], f"task_categories {data.get('task_categories')}")
    expect("LeRobot" in (data.get("tags") or []), f"tags {data.get('tags')} lack LeRobot")
    configs = data.get("configs") or []
    expect(len(configs) == 1 and configs[0].get("config_name") == "default", f"configs {configs}")
    matched = sorted(root.glob(configs[0]["data_files"]))
    expect(matched == sorted((root / "data").glob("chunk-*/file-*.parquet")) and matched,
           f"data_files {configs[0]['data_files']!r} matches {matched}")
    expect(info["source"]["sha256"] in card.text, "the card does not name the source file's sha256")
    for name, span in info["splits"].items():
        expect(f"| {name} | {span} |" in card.text, f"the card lacks split {name} {span}")
    return f"license {data['license']}, tags {data['tags']}, data_files {configs[0]['data_files']}"


CHECKS: list[tuple[str, Callable[[dict], str]]] = [
    ("LeRobotDataset loads the folder", check_loads),
    ("its frames are the parquet's", check_frames),
    ("per-episode stats are LeRobot's compute_episode_stats", check_episode_stats_are_lerobots),
    ("stats.json is LeRobot's aggregate of them", check_stats_json_is_lerobots_aggregate),
    ("QUANTILES normalization", check_quantiles_normalizer),
    ("split_dataset", check_split_dataset),
    ("dataset card", check_card),
]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", type=Path, help="an exported LeRobot folder")
    args = parser.parse_args(argv)
    root = args.root.resolve()
    if not (root / "meta/info.json").is_file():
        print(f"lerobot-check: {root} is not an export (no meta/info.json)", file=sys.stderr)
        return 2
    import lerobot
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    start = time.perf_counter()
    print(f"lerobot {lerobot.__version__} on {root}")
    failed = 0
    with tempfile.TemporaryDirectory(prefix="lerobot-check.") as work:
        try:
            ctx = {"root": root, "work": Path(work), "info": json.loads((root / "meta/info.json").read_text()),
                   "stats": json.loads((root / "meta/stats.json").read_text()), "frames": frames(root),
                   "episodes": episode_rows(root), "dataset": LeRobotDataset(REPO_ID, root=root)}
        except Exception as e:
            print(f"FAIL  LeRobotDataset({REPO_ID!r}, root={str(root)!r}): {type(e).__name__}: {e}", file=sys.stderr)
            return 1
        for title, check in CHECKS:
            try:
                print(f"ok    {title}: {check(ctx)}")
            except CheckFailed as e:
                failed += 1
                print(f"FAIL  {title}: {e}", file=sys.stderr)
            except Exception as e:
                failed += 1
                print(f"FAIL  {title}: {type(e).__name__}: {e}", file=sys.stderr)
                traceback.print_exc(limit=-3)
    elapsed = time.perf_counter() - start
    if failed:
        print(f"lerobot-check: {failed} of {len(CHECKS)} checks FAILED ({elapsed:.1f} s)", file=sys.stderr)
        return 1
    print(f"lerobot-check: all {len(CHECKS)} checks passed ({elapsed:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
