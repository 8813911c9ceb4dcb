"""A MuJoCo-backed model's validation: its q RMSE over the first validation trajectories, started as the
evaluation starts it (exactly, or from observations at the end of the observed prefix, from the state its own
rollout fits to the prefix)."""

from __future__ import annotations

from collections.abc import Callable

import mujoco
import numpy as np

from pipeline.data import sensors
from pipeline.data.dataset import Dataset
from pipeline.data.schema import CTRL_OBS, Q_OBS
from pipeline.runs import estimate
from pipeline.runs.options import OBSERVED


def mujoco_val_rmse(roll: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray], ds: Dataset,
                    observations: str, trajectories: int, horizon_s: float, mj: mujoco.MjModel) -> float:
    """A MuJoCo-backed model's q RMSE over ``horizon_s`` of the first validation trajectories, started as the
    evaluation starts it: exactly, or from observations at the end of the observed prefix, from the state its
    own rollout fits to the prefix (``estimate.fit_mujoco_start``), against the observed q.

    Args:
        roll: (q0, v0, ctrl) -> (N, steps + 1, nq) the model's q from every joint's (N, nq), (N, nv) states under
            (N, steps + 1, nu) controls.
        mj: the model (its joint equalities), for the start fitted from observations.
    """
    n = min(trajectories, ds.trajectories("val"))
    steps = max(1, round(horizon_s / ds.dt))
    if observations == OBSERVED:
        a = ds.read("val", [Q_OBS, CTRL_OBS], trajectories=slice(0, n))
        target, ctrl = a[Q_OBS], a[CTRL_OBS]
        t0 = min(estimate.prefix_records(ds.dt), target.shape[1] - 2)
        q0, v0 = sensors.estimate_state(target[:, : sensors.STATE_WINDOW], ds.dt)
        prefix = ctrl[:, : t0 + 1]
        q0, v0 = estimate.fit_mujoco_start(
            mj, lambda q, v, rows: roll(q, v, prefix[rows]), target[:, : t0 + 1], q0, v0)
        steps = min(steps, target.shape[1] - 1 - t0)
        q = roll(q0, v0, ctrl[:, : t0 + steps + 1])[:, t0:]
    else:
        a = ds.read("val", ["q", "qdot", "ctrl"], trajectories=slice(0, n))
        t0, target, ctrl = 0, a["q"], a["ctrl"]
        steps = min(steps, target.shape[1] - 1)
        q = roll(a["q"][:, 0], a["qdot"][:, 0], ctrl[:, : steps + 1])
    return float(np.sqrt(np.mean((q[:, 1:] - target[:, t0 + 1 : t0 + steps + 1]) ** 2)))
