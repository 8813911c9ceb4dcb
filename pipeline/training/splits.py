"""A dataset's split as tensors, and the windows and starts the training loop draws from it.

From the exact arrays (``load_split``: states, their rates, controls) or, from observations
(``observed_split``: the observed angles and controls alone, with the states a smoothing
differentiator estimates from them), or the paper's table (``paper_split``).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from pipeline import learners
from pipeline.data import sensors
from pipeline.data.dataset import Coordinates, Dataset, DatasetError
from pipeline.data.schema import CTRL_OBS, Q_OBS, Q_OBS_IND


@dataclasses.dataclass(frozen=True)
class Trajectories:
    """One split as tensors: states x = (q, p), their rates, controls; each (N, T, dim).

    From observations (``--observations q``), x = (q, q') and its rates are the smoothing
    differentiator's estimates from the observed angles (``sensors.smoothed_states``), u the observed
    controls, and ``q_obs`` the observed angles themselves, which the output-error loss matches.
    """

    x: torch.Tensor
    xdot: torch.Tensor
    u: torch.Tensor
    q_obs: torch.Tensor | None = None

    @property
    def n(self) -> int:
        return self.x.shape[-1] // 2


def load_split(ds: Dataset, split: str, keys: tuple[str, str, str, str], dtype: torch.dtype,
               device: str, trajectories: slice | None = None) -> Trajectories:
    a = ds.read(split, [*keys, "ctrl"], trajectories=trajectories)
    q, p, qd, pd = (torch.as_tensor(a[k], dtype=dtype, device=device) for k in keys)
    u = torch.as_tensor(a["ctrl"], dtype=dtype, device=device)
    return Trajectories(x=torch.cat([q, p], -1), xdot=torch.cat([qd, pd], -1), u=u)


def observed_split(ds: Dataset, split: str, q_key: str, dtype: torch.dtype, device: str,
                   trajectories: slice | None = None) -> Trajectories:
    """A split as its sensors saw it: the observed angles ``q_key`` and controls, and the states estimated
    from them. Nothing else of the file is read."""
    a = ds.read(split, [q_key, CTRL_OBS], trajectories=trajectories)
    q_hat, qd_hat = sensors.smoothed_states(a[q_key], ds.dt)
    qdd_hat = np.gradient(qd_hat, ds.dt, axis=1)
    tensor = lambda v: torch.as_tensor(v, dtype=dtype, device=device)  # noqa: E731
    return Trajectories(x=tensor(np.concatenate([q_hat, qd_hat], -1)),
                        xdot=tensor(np.concatenate([qd_hat, qdd_hat], -1)), u=tensor(a[CTRL_OBS]),
                        q_obs=tensor(a[q_key]))


def observed_key(ds: Dataset, coords: Coordinates) -> str:
    """The observed angles in a coordinate system's columns (``q_obs`` or ``q_obs_ind``).

    Raises:
        DatasetError: a file without observations.
    """
    key = Q_OBS_IND if coords.reduced else Q_OBS
    if key not in ds.arrays_in[ds.splits[0]]:
        raise DatasetError(f"{ds.path} has no observations ({key}): make it with pipeline data --noise q=SIGMA")
    return key


def paper_split(ds: Dataset, dtype: torch.dtype, device: str) -> Trajectories:
    """The (750, 4) [q, p, q', p'] table as one trajectory with zero control."""
    if not ds.has("paper_table"):
        raise DatasetError(f"{ds.path} has no paper_table (only single-joint datasets do)")
    table = torch.as_tensor(ds.root("paper_table"), dtype=dtype, device=device)
    m = len(ds.attrs["actuator_names"])
    return Trajectories(x=table[None, :, :2], xdot=table[None, :, 2:], u=table.new_zeros(1, len(table), m))



def windows(data: Trajectories, k: int, size: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Random windows: x_seq (size, k + 1, 2n), u_seq (size, k, m)."""
    N, T = data.x.shape[:2]
    b = torch.randint(N, (size,), generator=gen).to(data.x.device)
    t0 = torch.randint(T - k, (size,), generator=gen).to(data.x.device)
    steps = torch.arange(k + 1, device=data.x.device)
    t = t0[:, None] + steps[None]
    return data.x[b[:, None], t], data.u[b[:, None], t[:, :-1]]


def observed_windows(data: Trajectories, k: int, size: int,
                      gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Random windows of observed data: the estimated (q, q') at their first record (size, n) each,
    their controls (size, k, m) and observed angles of records 1 .. k (size, k, n)."""
    N, T = data.x.shape[:2]
    b = torch.randint(N, (size,), generator=gen).to(data.x.device)
    t0 = torch.randint(T - k, (size,), generator=gen).to(data.x.device)
    t = t0[:, None] + torch.arange(k + 1, device=data.x.device)[None]
    n, start = data.n, data.x[b, t0]
    return start[:, :n], start[:, n:], data.u[b[:, None], t[:, :-1]], data.q_obs[b[:, None], t[:, 1:]]


def observed_start(data: Trajectories, model: learners.Learner, dt: float) -> tuple[int, torch.Tensor]:
    """Where a rollout from observations starts (the last record of the first ``STATE_WINDOW``) and the
    model's own state there, estimated from those records alone (what a user has before t0)."""
    t0 = sensors.STATE_WINDOW - 1
    q0, qd0 = sensors.estimate_state(data.q_obs[:, : t0 + 1].cpu().numpy(), dt, at=t0)
    like = lambda v: torch.as_tensor(v, dtype=data.x.dtype, device=data.x.device)  # noqa: E731
    return t0, model.state_from_velocity(like(q0), like(qd0))
