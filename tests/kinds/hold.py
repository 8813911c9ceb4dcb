"""``hold``: every joint held where it starts, a kind as a new one is added (docs/development.md, "How to add a
kind"): its config, its loaded run and its ``Kind``, in one file, joined to a registry by one line.

It learns nothing: its run folder records its validation error, and its rollout is its start, held. Neither a
candidate for the best plain reference (``reference``) nor a physics-informed model (``physics_informed``), it is
a row of its own in every table, judged by no target.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.data.dataset import Dataset, coordinates
from pipeline.records.run import Best, Epoch, RunRecord
from pipeline.runs.checkpoint import Checkpoint
from pipeline.runs.kind import Frame, Kind, Prediction, Predictor, Progress, RolloutStart
from pipeline.runs.options import SHARED, RunOptions
from pipeline.runs.validation import mujoco_val_rmse
from pipeline.runs.writer import RunWriter
from pipeline.sim.models import from_xml


@dataclasses.dataclass(frozen=True)
class HoldConfig(RunOptions):
    """No options of its own: what it is given and how it is validated are the shared ones."""


def held(q0: np.ndarray, records: int) -> np.ndarray:
    """(N, records, n) every start (N, n) repeated."""
    return np.repeat(q0[:, None], records, axis=1)


class HoldPredictor(Predictor):
    def rollout(self, start: RolloutStart, steps: int, frame: Frame) -> Prediction:
        t0 = time.perf_counter()
        q0, _ = start.estimate if start.estimate is not None else frame.in_coordinates(start.qpos, start.qvel)
        q = held(q0, steps + 1)
        return Prediction(q=q, p=frame.momenta(q, np.zeros_like(q)), energy=None, seconds=time.perf_counter() - t0)


class Hold(Kind):
    name = "hold"
    family = "baseline"
    deterministic = True
    tunable = False
    multi_step = False
    benchmarked = False
    options = HoldConfig
    unused = SHARED - {"observations", "val_trajectories", "val_horizon_s"}

    def configure(self, options: Mapping[str, Any], *, preset: str | None = None) -> HoldConfig:
        self.check_options(options)
        return HoldConfig(**options)

    def train(self, config: HoldConfig, data: Path, out: Path, *, resume: bool = False,
              progress: Progress | None = None) -> RunRecord:
        t0 = time.perf_counter()
        with Dataset(data) as ds:
            ds.check_finite()
            provenance = ds.trained_on(["q_obs"] if config.observed else ["q"], coordinates(ds))
            shape = {"n": len(coordinates(ds).joints), "m": len(ds.attrs["actuator_names"])}
            val = mujoco_val_rmse(lambda q0, v0, u: held(q0, u.shape[1]), ds, config.observations,
                                  config.val_trajectories, config.val_horizon_s, from_xml(ds.model_xml))
        train_config = {"kind": self.name, **config.to_dict(), "preset": None}
        writer = RunWriter(out, self.key(config, provenance.sha256), progress=progress)
        writer.begin()
        writer.checkpoint(Checkpoint(kind=self.name, train_config=train_config, learner_config=shape,
                                     dataset=provenance.to_dict()).payload())
        epoch = Epoch(epoch=0, train_loss=val, val_rollout_rmse=val)
        writer.epoch(epoch)
        return writer.finish(train_config=train_config, learner_config=shape, dataset=provenance, history=(epoch,),
                             best=Best(epoch=0, val_rollout_rmse=val), stopped="completed",
                             seconds=time.perf_counter() - t0, final=epoch)

    def load(self, checkpoint: Checkpoint, record: RunRecord, *, device: str = "cpu") -> HoldPredictor:
        return HoldPredictor()
