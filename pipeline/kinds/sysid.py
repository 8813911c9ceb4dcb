"""``sysid``: a prior MJCF fitted to a dataset (``training.sysid.fit``), as a kind whose rollouts are MuJoCo's own.

Its ``checkpoint.pt`` holds the fitted MJCF text (and the prior's), not weights; ``fitted.xml`` beside it is the
fit as a file to open in MuJoCo's viewer or simulate: the prior's own text, layout and comments, with every fitted
value written in and noted with its interval (``sim.fitted_mjcf``). ``run.json`` holds every
fitted parameter with its 95 % interval (the declared extras' among them: a tendon's slack, a joint's friction,
an actuator's transmission) and the flags on those the data does not identify, what was held
and why, the solver's status (a fit that stopped on its iteration budget says so, and competes as it is)
and the objective per iteration as its history. The fit is deterministic: every seed gives the same run.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from pipeline.data.dataset import Dataset, coordinates
from pipeline.records.run import Best, Epoch, Fit, RunRecord
from pipeline.runs import prior as priors
from pipeline.runs.checkpoint import Checkpoint
from pipeline.runs.kind import Frame, Kind, Prediction, Predictor, Progress, RolloutStart
from pipeline.runs.validation import mujoco_val_rmse
from pipeline.runs.writer import RunWriter
from pipeline.sim import fitted_mjcf, floors, simulate
from pipeline.sim.models import from_xml
from pipeline.training.sysid import SysidConfig, check_extras, fit

FITTED_MJCF = "fitted.xml"  # in the run folder: the prior's text with the fitted values written in and noted
GIVEN = "the nominal MJCF"


def available() -> bool:
    """Whether the ``sysid`` extra is installed (``mujoco.sysid`` imports without it, but exports nothing)."""
    try:
        from mujoco import sysid
    except ImportError:
        return False
    return hasattr(sysid, "optimize")


def rollout(mj: mujoco.MjModel, qpos0: np.ndarray, qvel0: np.ndarray, ctrl: np.ndarray,
            record_every: int) -> tuple[np.ndarray, np.ndarray]:
    """(q, q') of every joint, each (N, T, nq), of a model from (N, nq), (N, nv) states (projected onto its
    equalities) under (N, T, nu) controls, each held to the next record."""
    states = floors.mujoco_rollout(mj, qpos0, qvel0, ctrl, record_every, project=True)
    layout = simulate.state_layout(mj)
    return states[..., slice(*layout["qpos"])], states[..., slice(*layout["qvel"])]


class FittedPredictor(Predictor):
    """A fitted MJCF, rolled out by MuJoCo from every joint's state."""

    def __init__(self, mj: mujoco.MjModel):
        self.mj = mj

    def rollout(self, start: RolloutStart, steps: int, frame: Frame) -> Prediction:
        t0 = time.perf_counter()
        qpos, qvel = rollout(self.mj, start.qpos, start.qvel, start.ctrl[:, : steps + 1], frame.record_every)
        q, v = frame.in_coordinates(qpos, qvel)
        return Prediction(q=q, p=frame.momenta(q, v), energy=None, seconds=time.perf_counter() - t0)


class Sysid(Kind):
    """The nominal MJCF fitted with ``mujoco.sysid`` (``SysidConfig``): the white-box rung."""

    name = "sysid"
    family = "mjcf"
    given = GIVEN
    deterministic = True
    tunable = False
    multi_step = False
    benchmarked = False  # it needs a prior: the ladder's
    takes_prior = True
    fits_prior = True
    options = SysidConfig
    # A fit of whole trajectories from their own fitted starts, deterministic, with no torch and no windows.
    unused = frozenset({"seed", "threads", "train_trajectories", "window_starts", "continuity_weight", "start_lr"})
    files = (FITTED_MJCF,)
    mjcf_file = FITTED_MJCF

    def configure(self, options: Mapping[str, Any], *, preset: str | None = None) -> SysidConfig:
        self.check_options(options)
        return SysidConfig(**options)

    def train(self, config: SysidConfig, data: Path, out: Path, *, resume: bool = False,
              progress: Progress | None = None) -> RunRecord:
        """Fits the prior (the dataset's own model without one: the oracle case) and writes its run folder; a
        resume fits again (a fit is deterministic).

        Raises:
            ValueError: a prior whose joints, tendons or actuators are not the dataset's, a declared extra the prior
                cannot take (``training.sysid.check_extras``), or the extra missing.
            DatasetError: observations asked of a file without them.
        """
        cfg = config
        if not available():
            raise ValueError("the sysid learner needs mujoco.sysid: pip install -e '.[sysid]'")
        with Dataset(data) as ds:
            prior = priors.resolve(cfg.prior, ds.model_xml, data=str(ds.path))
            check_extras(prior.mj, cfg)  # the prior's structure, before the data
            ds.check_finite()
            t_start = time.perf_counter()
            result = fit(prior, ds, cfg)
            provenance = ds.trained_on(cfg.reads, coordinates(ds))
            learner_config = {"n": len(coordinates(ds).joints), "m": len(ds.attrs["actuator_names"])}
            fitted = from_xml(result.xml)
            every = int(ds.attrs["record_every"])
            val = mujoco_val_rmse(lambda q0, v0, u: rollout(fitted, q0, v0, u, every)[0], ds, cfg.observations,
                                  cfg.val_trajectories, cfg.val_horizon_s, fitted)
        train_config = {"kind": self.name, **cfg.to_dict(), "preset": None}
        writer = RunWriter(out, self.key(cfg, provenance.sha256), files=self.files)
        writer.begin()
        writer.checkpoint(Checkpoint(kind=self.name, xml=result.xml, prior_xml=prior.xml, train_config=train_config,
                                     learner_config=learner_config, dataset=provenance.to_dict()).payload())
        writer.file(FITTED_MJCF, fitted_mjcf.annotate(prior.xml, result.xml, result.parameters))
        history = tuple(Epoch(epoch=i, train_loss=value) for i, value in enumerate(result.objective))
        stopped = ("converged" if result.converged else "not converged") + \
            f" after {result.iterations} iterations ({result.status})"
        return writer.finish(
            train_config=train_config, learner_config=learner_config, dataset=provenance, history=history,
            best=Best(epoch=max(0, len(history) - 1), val_rollout_rmse=val), stopped=stopped,
            seconds=time.perf_counter() - t_start, final=history[-1] if history else None, prior=prior.record(),
            fit=Fit(parameters=result.parameters, held=result.held, trajectories=result.trajectories,
                    observations=result.observations, iterations=result.iterations, status=result.status,
                    converged=result.converged, rms_residual=result.rms_residual, seconds=result.seconds))

    def load(self, checkpoint: Checkpoint, record: RunRecord, *, device: str = "cpu") -> FittedPredictor:
        return FittedPredictor(from_xml(checkpoint.xml))

    def summary(self, record: RunRecord) -> str:
        return (f"{self.name}: {record.stopped} in {record.seconds:.0f} s; residual {record.fit.rms_residual:.3g} rad, "
                f"val {record.val_horizon_s:g} s rollout RMSE {record.best.val_rollout_rmse:.3g} rad")
