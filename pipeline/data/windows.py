"""Windows of a split as a ``torch.utils.data.Dataset``, for training one's own models on the data.

Item i is one window of ``k`` record steps: the state x_t = (q, s) at its start, the controls
u_t .. u_{t+k-1} held over its steps, and the state x_{t+k} at its end, each read lazily from the
HDF5 file (``pipeline.data.dataset.Dataset``, which reopens itself in each DataLoader worker).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset as TorchDataset

from pipeline.data.dataset import Dataset, coordinate_keys


class Windows(TorchDataset):
    """Every window of ``steps`` records of a split, in (trajectory, start) order.

    Args:
        path: the dataset file.
        split: ``train``, ``val``, ``test`` or ``test_ood``.
        steps: records per window (k >= 1).
        coordinates: ``auto``, ``independent`` or ``full`` (``dataset.coordinate_keys``).
        state: ``momentum`` (x = (q, p)) or ``velocity`` (x = (q, q')).
        stride: records between consecutive window starts.
        dtype: of the returned tensors.

    Raises:
        DatasetError: an unreadable file, an unknown split or coordinates it lacks.
        ValueError: ``steps`` or ``stride`` below 1, or windows longer than a trajectory.
    """

    def __init__(self, path: Path | str, split: str = "train", steps: int = 8, *, coordinates: str = "auto",
                 state: str = "momentum", stride: int = 1, dtype: torch.dtype = torch.float32) -> None:
        self.ds = Dataset(path)
        if steps < 1 or stride < 1:
            raise ValueError(f"steps and stride must be >= 1, got {steps} and {stride}")
        self.keys = coordinate_keys(self.ds, coordinates, state)[:2]
        self.split, self.steps, self.stride, self.dtype = split, steps, stride, dtype
        self.n_trajectories = self.ds.trajectories(split)
        length = len(self.ds.time(split))
        if steps >= length:
            raise ValueError(f"windows of {steps} steps need trajectories longer than their {length} records")
        self.per_trajectory = (length - 1 - steps) // stride + 1
        self.dt = self.ds.dt

    def __len__(self) -> int:
        return self.n_trajectories * self.per_trajectory

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        """``x0`` (2n,), ``u`` (steps, m), ``x1`` (2n,) and ``trajectory``, ``start`` (record index)."""
        if not -len(self) <= index < len(self):
            raise IndexError(f"window {index} out of range for {len(self)} windows")
        trajectory, offset = divmod(index % len(self), self.per_trajectory)
        start = offset * self.stride
        a = self.ds.read(self.split, [*self.keys, "ctrl"], trajectories=slice(trajectory, trajectory + 1),
                         samples=slice(start, start + self.steps + 1))  # this window's records only
        x = np.concatenate([a[self.keys[0]][0], a[self.keys[1]][0]], axis=-1)
        as_tensor = lambda v: torch.as_tensor(v, dtype=self.dtype)  # noqa: E731
        return {"x0": as_tensor(x[0]), "u": as_tensor(a["ctrl"][0, : self.steps]),
                "x1": as_tensor(x[-1]), "trajectory": torch.tensor(trajectory), "start": torch.tensor(start)}
