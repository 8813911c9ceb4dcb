"""``residual``: a prior MJCF rolled out by MuJoCo with a learned generalised force (``training.residual``), as a
kind whose rollouts are MuJoCo's own.

Its prior is an MJCF file or a MuJoCo-backed run folder (a sysid fit: ``--prior RUNS/sysid``). Its
``checkpoint.pt`` holds the prior's text (``xml``: what its rollouts step) and the correction's weights;
``run.json`` its validation history and, from observations, the free starts' last continuity gap.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import torch

from pipeline.data.dataset import Dataset, coordinates
from pipeline.records.run import Best, Epoch, RunRecord
from pipeline.runs import prior as priors
from pipeline.runs.checkpoint import Checkpoint
from pipeline.runs.kind import Frame, Kind, Prediction, Predictor, Progress, RolloutStart
from pipeline.runs.validation import mujoco_val_rmse
from pipeline.runs.writer import RunWriter
from pipeline.sim import constraints, stepping
from pipeline.sim.models import from_xml
from pipeline.training.residual import Correction, ResidualConfig, fit, rollout

GIVEN = "the nominal MJCF"


class ResidualPredictor(Predictor):
    """The prior stepped by MuJoCo with the trained correction's force."""

    def __init__(self, records: stepping.MjRecords, correction: Correction):
        self.records = records
        self.correction = correction.eval()

    def states(self, qpos0: np.ndarray, qvel0: np.ndarray, ctrl: np.ndarray,
               steps: int) -> tuple[np.ndarray, np.ndarray]:
        """(q, q') of every joint, each (N, steps + 1, n), from states projected onto the equalities."""
        mj = self.records.mj
        qpos0, qvel0 = constraints.project(mj, constraints.reduction(mj), qpos0, qvel0)
        with torch.no_grad():
            x = rollout(self.records, self.correction, torch.as_tensor(np.concatenate([qpos0, qvel0], -1)), ctrl,
                        steps).numpy()
        return x[..., : mj.nq], x[..., mj.nq :]

    def rollout(self, start: RolloutStart, steps: int, frame: Frame) -> Prediction:
        t0 = time.perf_counter()
        qpos, qvel = self.states(start.qpos, start.qvel, start.ctrl, steps)
        q, v = frame.in_coordinates(qpos, qvel)
        return Prediction(q=q, p=frame.momenta(q, v), energy=None, seconds=time.perf_counter() - t0)


def _correction(mj: mujoco.MjModel, cfg: ResidualConfig) -> Correction:
    return Correction(mj.nq, mj.nv, mj.ntendon, mj.nu, cfg.hidden, cfg.activation)


def _records(prior: priors.Prior, ds: Dataset, cfg: ResidualConfig) -> stepping.MjRecords:
    """The prior's stepper at the dataset's record interval, checked to be differentiable and to divide it."""
    stepping.check_model(prior.mj)
    every = int(ds.attrs["record_every"])
    if round(ds.dt / prior.mj.opt.timestep) != every:
        raise ValueError(f"{prior.where}: its timestep {prior.mj.opt.timestep:g} s does not divide the dataset's "
                         f"records ({ds.dt:g} s) into {every} steps")
    return stepping.MjRecords(prior.mj, every, threads=cfg.rollout_threads)


class Residual(Kind):
    """A prior MJCF plus a learned generalised force, both in MuJoCo's step (``ResidualConfig``)."""

    name = "residual"
    family = "mjcf"
    given = GIVEN
    tunable = False  # its budget is its own (steps of finite-differenced MuJoCo), as sysid's is
    multi_step = False  # always trained on the multi-step output error
    benchmarked = False  # it needs a prior: the ladder's
    takes_prior = True
    options = ResidualConfig

    def configure(self, options: Mapping[str, Any], *, preset: str | None = None) -> ResidualConfig:
        self.check_options(options)
        return ResidualConfig(**options)

    def train(self, config: ResidualConfig, data: Path, out: Path, *, resume: bool = False,
              progress: Progress | None = None) -> RunRecord:
        """Trains the correction on the prior (the dataset's own model without one) and writes its run folder; a
        resume trains again (a run is a function of its seed).

        Raises:
            ValueError: a prior that is not an MJCF or a MuJoCo-backed run folder, or whose joints, tendons or
                actuators are not the dataset's; a model MuJoCo's step cannot be differentiated on.
            GradientError: a non-finite gradient (the step and the window named), before anything is written.
        """
        cfg = config
        with Dataset(data) as ds:
            ds.check_finite()
            prior = priors.resolve(cfg.prior, ds.model_xml, data=str(ds.path))
            records = _records(prior, ds, cfg)
            checking = ResidualPredictor(records, _correction(prior.mj, cfg))

            def validate(correction: Correction) -> float:
                checking.correction = correction
                with torch.no_grad():
                    return mujoco_val_rmse(lambda q0, v0, u: checking.states(q0, v0, u, u.shape[1] - 1)[0], ds,
                                           cfg.observations, cfg.val_trajectories, cfg.val_horizon_s, prior.mj)

            provenance = ds.trained_on(cfg.reads, coordinates(ds))
            writer = RunWriter(out, self.key(cfg, provenance.sha256), progress=progress)
            result = fit(prior, ds, cfg, validate, records, progress=writer.epoch)
        mj = prior.mj
        learner_config = {"n": len(coordinates(ds).joints), "m": mj.nu, "nq": mj.nq, "nv": mj.nv,
                          "ntendon": mj.ntendon, "continuity_rms": result.continuity_rms,
                          "output_scale": result.output_scale}
        train_config = {"kind": self.name, **cfg.to_dict(), "preset": None}
        writer.begin()
        writer.checkpoint(Checkpoint(kind=self.name, xml=prior.xml, prior_xml=prior.xml, weights=result.weights,
                                     epoch=result.best_step, train_config=train_config,
                                     learner_config=learner_config, dataset=provenance.to_dict()).payload())
        history = tuple(Epoch(epoch=step, train_loss=loss, **({"val_rollout_rmse": val} if val is not None else {}))
                        for step, loss, val in result.history)
        return writer.finish(train_config=train_config, learner_config=learner_config, dataset=provenance,
                             history=history, best=Best(epoch=result.best_step, val_rollout_rmse=result.best_val),
                             stopped=result.stopped, seconds=result.seconds, final=history[-1],
                             prior=prior.record())

    def load(self, checkpoint: Checkpoint, record: RunRecord, *, device: str = "cpu") -> ResidualPredictor:
        if checkpoint.xml is None:
            raise ValueError("a residual run of an earlier form (physical's closed form read from a prior, with no "
                             "MJCF in its checkpoint): train it again")
        cfg = ResidualConfig.from_dict(checkpoint.train_config)
        mj = from_xml(checkpoint.xml)
        correction = _correction(mj, cfg)
        correction.load_state_dict(checkpoint.weights)
        every = record.dataset.record_every or round(record.dataset.dt / mj.opt.timestep)
        return ResidualPredictor(stepping.MjRecords(mj, every, threads=cfg.rollout_threads), correction)

    def summary(self, record: RunRecord) -> str:
        gap = record.learner_config.get("continuity_rms")
        return (f"{self.name}: {record.stopped} in {record.seconds:.0f} s; best step {record.best.epoch}, "
                f"val {record.val_horizon_s:g} s rollout RMSE {record.best.val_rollout_rmse:.3g} rad"
                + (f", free starts' continuity gap {gap:.3g} rad" if gap is not None else ""))
