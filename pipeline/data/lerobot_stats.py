"""LeRobot's statistics of a dataset's features, as its writer computes them (lerobot 0.4.4,
``datasets/compute_stats.py``): each episode's min, max, mean, std, count and quantiles (histogram estimates), and
their merge into ``stats.json`` as LeRobot's own tools rebuild it (``pipeline.data.export``).
"""

from __future__ import annotations

import numpy as np

# LeRobot's statistics (lerobot/datasets/compute_stats.py): per feature min, max, mean, std, count and
# the quantiles of DEFAULT_QUANTILES, keyed as its RunningQuantileStats names them.
QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
# RunningQuantileStats' num_quantile_bins: its quantiles are read off a histogram of this many bins.
QUANTILE_BINS = 5000
# The margin it puts around [min, max] for the histogram's outer edges.
QUANTILE_EDGE_PAD = 1e-10


def histogram_quantiles(x: np.ndarray) -> dict[str, np.ndarray]:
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


def feature_stats(values: np.ndarray) -> dict[str, np.ndarray]:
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
    quantiles = histogram_quantiles(wide) if len(x) >= 2 else {key: stats["mean"].copy() for key in QUANTILES}
    return {**stats, **quantiles}


def aggregate(episodes: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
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


def episode_columns(stats: dict[str, dict[str, np.ndarray]]) -> dict[str, list]:
    """An episode's statistics as ``meta/episodes`` columns, ``stats/<feature>/<stat>``: LeRobot's
    ``flatten_dict({"stats": ...})`` of them, each a list (float64, or int64 for ``count`` and an
    integer feature's ``min``/``max``), as its ``_flush_metadata_buffer`` writes them with pyarrow."""
    return {f"stats/{feature}/{stat}": value.tolist() for feature, s in stats.items() for stat, value in s.items()}


def stats_json(episodes: list[dict[str, dict[str, np.ndarray]]]) -> dict[str, dict[str, list]]:
    """``meta/stats.json``: every feature's per-episode statistics merged (``aggregate``)."""
    return {feature: {stat: value.tolist() for stat, value in aggregate([e[feature] for e in episodes]).items()}
            for feature in episodes[0]}
