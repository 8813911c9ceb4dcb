"""What a real finger's sensors give: noisy, quantised joint angles and the controls as observed.

A dataset made with ``pipeline data --noise q=SIGMA[,ctrl=SIGMA] [--encoder-resolution RAD]`` stores,
in every split and beside the exact arrays, the observations a user of a real finger has:

    q_obs       (trajectory, T, nq)    every joint's encoder: q + N(0, sigma_q^2), then rounded to the
                                       nearest multiple of the resolution (when one is given)
    q_obs_ind   (trajectory, T, n_ind) the independent joints' columns of q_obs (models with joint
                                       equalities only): the same readings, not a second draw
    ctrl_obs    (trajectory, T, nu)    the controls as observed: ctrl + N(0, sigma_ctrl^2)

Each carries ``units`` and ``names`` as its exact array does, and the noise model as attributes
(``observation_of``, ``noise_sigma``, ``resolution``, ``noise_model``). The noise of trajectory i of a
split is drawn from its own stream, seeded by (the config's seed, the split, i): a dataset is the
same however its trajectories were chunked, in process or on Ray.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from pipeline.data.schema import CTRL_OBS, Q_OBS, Q_OBS_IND
from pipeline.sim.plan import NOISE_KEYS, SPLITS, DataConfig

# What each observation array is of.
OBSERVATIONS = {Q_OBS: "q", Q_OBS_IND: "q_ind", CTRL_OBS: "ctrl"}
_STREAM = 0x5E5  # keeps the sensors' streams apart from any other use of the seed


def _sigma(cfg: DataConfig, key: str) -> float:
    """The standard deviation ``--noise`` gives ``key`` (one of plan.NOISE_KEYS), 0 where it gives none."""
    if key not in NOISE_KEYS:
        raise KeyError(f"no noise is given for {key!r}: expected one of {NOISE_KEYS}")
    return float(dict(cfg.noise).get(key, 0.0))


def observed(cfg: DataConfig) -> bool:
    """Whether a config stores observations: some noise, or a resolution, was asked for."""
    return bool(cfg.noise) or cfg.encoder_resolution > 0


def quantise(values: np.ndarray, resolution: float) -> np.ndarray:
    """Rounds to the nearest multiple of ``resolution`` (an encoder's step); 0 leaves values as they are."""
    return values if resolution <= 0 else resolution * np.round(values / resolution)


def observe(cfg: DataConfig, split: str, first: int, arrays: Mapping[str, np.ndarray],
            independent: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The observation arrays of trajectories ``first``, ``first + 1``, ... of ``split``.

    Args:
        cfg: the dataset's config (its ``noise``, ``encoder_resolution`` and ``seed``).
        split: the split the trajectories belong to.
        first: the index within the split of ``arrays``' first trajectory.
        arrays: the exact arrays, at least ``q`` and ``ctrl`` (trajectory, T, dim).
        independent: the columns of q (``jnt_qposadr``) of the independent joints (``q_obs_ind``), or None.
    """
    q, ctrl = np.asarray(arrays["q"]), np.asarray(arrays["ctrl"])
    sigma_q, sigma_u = _sigma(cfg, "q"), _sigma(cfg, "ctrl")
    q_obs, ctrl_obs = np.empty_like(q), np.empty_like(ctrl)
    for i in range(q.shape[0]):
        rng = np.random.default_rng([cfg.seed, _STREAM, SPLITS.index(split), first + i])
        q_obs[i] = quantise(q[i] + sigma_q * rng.standard_normal(q[i].shape), cfg.encoder_resolution)
        ctrl_obs[i] = ctrl[i] + sigma_u * rng.standard_normal(ctrl[i].shape)
    out = {Q_OBS: q_obs, CTRL_OBS: ctrl_obs}
    if independent is not None:
        out[Q_OBS_IND] = q_obs[..., np.asarray(independent)]
    return out


def describe(cfg: DataConfig, key: str) -> dict[str, str | float]:
    """The noise model's attributes of an observation array."""
    of = OBSERVATIONS[key]
    resolution = cfg.encoder_resolution if of != "ctrl" else 0.0
    sigma = _sigma(cfg, "ctrl" if of == "ctrl" else "q")
    model = f"{of} + N(0, sigma^2)" + (", rounded to the nearest multiple of resolution" if resolution > 0 else "")
    return {"observation_of": of, "noise_sigma": sigma, "resolution": resolution, "noise_model": model}


# Records an observed state is estimated from (80 ms at 100 Hz): well inside the finger's fastest
# period, and long enough to average the encoders' noise out of the estimated q'.
STATE_WINDOW = 9


def _weights(window: int, at: int, dt: float) -> np.ndarray:
    """(2, window): the least-squares quadratic's value and slope at sample ``at``, as weights of the samples."""
    t = dt * (np.arange(window) - at)
    return np.linalg.pinv(np.vander(t, 3, increasing=True))[:2]


def estimate_state(q: np.ndarray, dt: float, at: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(q, q') at sample ``at`` of a window of observed angles, from a least-squares quadratic in time
    over the whole window (a Savitzky-Golay smoothing differentiator).

    Args:
        q: (..., W, dim) observed angles, W >= 3 consecutive records (any leading shape: trajectories).
        dt: the record interval (s).
        at: the sample to estimate at: 0 (the window's start) to W - 1 (its end, the latest record).

    Raises:
        ValueError: a window shorter than 3 records or ``at`` outside it.
    """
    q = np.asarray(q, dtype=float)
    if q.ndim < 2 or q.shape[-2] < 3:
        raise ValueError(f"a state is estimated from at least 3 records of (records, joints), got shape {q.shape}")
    if not 0 <= at < q.shape[-2]:
        raise ValueError(f"at must be a sample of the window (0 to {q.shape[-2] - 1}), got {at}")
    value, slope = np.einsum("kw,...wd->k...d", _weights(q.shape[-2], at, dt), q)
    return value, slope


def smoothed_states(q: np.ndarray, dt: float, window: int = STATE_WINDOW) -> tuple[np.ndarray, np.ndarray]:
    """(q, q') at every record of (..., T, dim) observed angles: ``estimate_state`` over the window
    centred on each record, shifted inward at a trajectory's ends (where it has fewer neighbours).

    Raises:
        ValueError: trajectories shorter than the window, or an even window (no centre).
    """
    q = np.asarray(q, dtype=float)
    T = q.shape[-2]
    if window % 2 == 0 or window < 3 or T < window:
        raise ValueError(f"an odd window of at least 3 records within the trajectories ({T}), got {window}")
    starts = np.clip(np.arange(T) - window // 2, 0, T - window)
    at = np.arange(T) - starts
    weights = np.stack([_weights(window, a, dt) for a in range(window)])[at]  # (T, 2, window)
    windows = q[..., starts[:, None] + np.arange(window), :]  # (..., T, window, dim)
    value = np.einsum("tw,...twd->...td", weights[:, 0], windows)
    slope = np.einsum("tw,...twd->...td", weights[:, 1], windows)
    return value, slope
