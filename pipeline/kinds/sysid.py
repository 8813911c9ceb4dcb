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

import dataclasses
import hashlib
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from pipeline.codepaths import code_paths
from pipeline.data import sensors
from pipeline.data.dataset import Dataset, coordinates
from pipeline.files import atomic_write_text
from pipeline.records.run import RUN_JSON, Best, Epoch, Fit, Machine, RunRecord
from pipeline.runs import estimate
from pipeline.runs.checkpoint import CHECKPOINT, LAST, Checkpoint, mjcf_text, save_checkpoint
from pipeline.runs.kind import Frame, Kind, Model, Prediction, Start
from pipeline.sim import fitted_mjcf, floors, priors, simulate
from pipeline.sim.models import from_xml
from pipeline.training.sysid import SysidConfig, check_extras, fit

FITTED_MJCF = "fitted.xml"  # in the run folder: the prior's text with the fitted values written in and noted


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


class FittedModel(Model):
    """A fitted MJCF, rolled out by MuJoCo from every joint's state."""

    def __init__(self, mj: mujoco.MjModel):
        self.mj = mj

    def rollout(self, start: Start, steps: int, frame: Frame) -> Prediction:
        t0 = time.perf_counter()
        qpos, qvel = rollout(self.mj, start.qpos, start.qvel, start.ctrl[:, : steps + 1], frame.record_every)
        q, v = frame.in_coordinates(qpos, qvel)
        return Prediction(q=q, p=frame.momenta(q, v), energy=None, seconds=time.perf_counter() - t0)


def val_rmse(roll: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray], ds: Dataset, observations: str,
             trajectories: int, horizon_s: float, mj: mujoco.MjModel | None = None) -> float:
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
    if observations == "q":
        a = ds.read("val", ["q_obs", "ctrl_obs"], trajectories=slice(0, n))
        target, ctrl = a["q_obs"], a["ctrl_obs"]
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


class Sysid(Kind):
    """The nominal MJCF fitted with ``mujoco.sysid`` (``SysidConfig``): the white-box rung."""

    name = "sysid"
    family = "mjcf"  # given the nominal MJCF
    deterministic = True
    tunable = False
    multi_step = False
    takes_prior = True
    fits_prior = True
    options = SysidConfig

    def configure(self, options: Mapping[str, Any], *, preset: str | None = None) -> SysidConfig:
        fields = {f.name for f in dataclasses.fields(SysidConfig)}
        return SysidConfig(**{k: v for k, v in options.items() if k in fields})

    def train(self, config: SysidConfig, data: Path, out: Path, *, resume: bool = False,
              progress: Callable[[Mapping[str, Any]], None] | None = None) -> RunRecord:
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
            xml = ds.model_xml
            if cfg.prior is not None:
                xml = mjcf_text(cfg.prior)
                priors.check_prior(xml, ds.model_xml, where=cfg.prior, data=str(ds.path))
            check_extras(mujoco.MjSpec.from_string(xml).compile(), cfg)  # the prior's structure, before the data
            ds.check_finite()
            t_start = time.perf_counter()
            result = fit(xml, ds, cfg)
            read = ["q_obs", "ctrl_obs"] if cfg.observations == "q" else ["q", "qdot", "ctrl"]
            provenance = ds.trained_on(read, coordinates(ds))
            learner_config = {"n": len(coordinates(ds).joints), "m": len(ds.attrs["actuator_names"])}
            fitted = from_xml(result.xml)
            val = val_rmse(lambda q0, v0, u: rollout(fitted, q0, v0, u, int(ds.attrs["record_every"]))[0], ds,
                           cfg.observations, cfg.val_trajectories, cfg.val_horizon_s, fitted)
        train_config = {"kind": self.name, **cfg.to_dict(),
                        "prior_sha256": hashlib.sha256(xml.encode()).hexdigest(), "preset": None}
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / RUN_JSON).unlink(missing_ok=True)  # the old record must not outlive the old fit
        (out / LAST).unlink(missing_ok=True)
        (out / FITTED_MJCF).unlink(missing_ok=True)
        save_checkpoint(out / CHECKPOINT, Checkpoint(kind=self.name, xml=result.xml, prior_xml=xml,
                                                     train_config=train_config, learner_config=learner_config,
                                                     dataset=provenance.to_dict()).payload())
        atomic_write_text(out / FITTED_MJCF, fitted_mjcf.annotate(xml, result.xml, result.parameters))
        history = tuple(Epoch(epoch=i, train_loss=value) for i, value in enumerate(result.objective))
        stopped = ("converged" if result.converged else "not converged") + \
            f" after {result.iterations} iterations ({result.status})"
        run = RunRecord(
            train_config=train_config, learner_config=learner_config, dataset=provenance, history=history,
            best=Best(epoch=max(0, len(history) - 1), val_rollout_rmse=val), stopped=stopped,
            seconds=time.perf_counter() - t_start, final=history[-1] if history else None, code_paths=code_paths(),
            machine=Machine.here(), mujoco=mujoco.__version__,
            fit=Fit(parameters=result.parameters, held=result.held, trajectories=result.trajectories,
                    observations=result.observations, iterations=result.iterations, status=result.status,
                    converged=result.converged, rms_residual=result.rms_residual, seconds=result.seconds))
        run.write(out)
        return run

    def load(self, checkpoint: Checkpoint, record: RunRecord, *, device: str = "cpu") -> FittedModel:
        return FittedModel(from_xml(checkpoint.xml))

    def summary(self, record: RunRecord) -> str:
        return (f"{self.name}: {record.stopped} in {record.seconds:.0f} s; residual {record.fit.rms_residual:.3g} rad, "
                f"val {record.val_horizon_s:g} s rollout RMSE {record.best.val_rollout_rmse:.3g} rad")
