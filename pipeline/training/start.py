"""What a run starts from: the splits it trains and validates on (``load_data``), how its parameters start
(``resolve_start``: least squares or at random) and its learner's config (``learner_config``:
the architecture, scales fitted to the training split, the mechanism's topology and the starting values)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import torch

from pipeline import learners
from pipeline.data.dataset import Dataset, DatasetError, coordinate_keys, coordinates
from pipeline.data.schema import CTRL_OBS
from pipeline.records.run import Init, TrainedOn
from pipeline.sim.models import couplings as model_couplings
from pipeline.sim.models import from_xml, joint_names
from pipeline.training.config import TRAIN_FIELDS, TrainConfig
from pipeline.training.splits import Trajectories, load_split, observed_key, observed_split, paper_split


@dataclasses.dataclass(frozen=True)
class TrainingData:
    """What a run trains and validates on, and where it came from."""

    ds: Dataset
    keys: tuple[str, ...]  # the arrays read: (q, s, q', s'), or the observed (q_obs, ctrl_obs)
    train: Trajectories
    val: Trajectories
    dt: float  # record interval (s)
    val_steps: int  # records of the validation rollout
    provenance: TrainedOn  # stored in every checkpoint and in run.json


def load_data(cfg: TrainConfig, data_path: Path, device: str, dtype: torch.dtype) -> TrainingData:
    """The training and validation splits in the config's coordinates, checked before anything is written."""
    ds = Dataset(data_path)
    ds.check_finite()  # the whole file: a run is judged on arrays it does not train on
    state = learners.LEARNERS[cfg.kind].state
    if cfg.paper_table and state != "momentum":
        raise ValueError(f"the paper table holds [q, p, q', p']: {cfg.kind}'s state is (q, q'), train it on the "
                         f"trajectories instead")
    coords = coordinates(ds, cfg.coordinates)
    if cfg.train_trajectories > ds.trajectories("train"):
        raise ValueError(f"train_trajectories {cfg.train_trajectories}: {data_path} has {ds.trajectories('train')} "
                         f"training trajectories")
    subset = slice(0, cfg.train_trajectories) if cfg.train_trajectories else None
    val_subset = slice(0, cfg.val_trajectories)
    if cfg.observed:
        q_key = observed_key(ds, coords)
        train = observed_split(ds, "train", q_key, dtype, device, trajectories=subset)
        val = observed_split(ds, "val", q_key, dtype, device, trajectories=val_subset)
        keys = (q_key, CTRL_OBS)
    else:  # exact labels: refused in one line by a file of recorded logs, which has none
        keys = coordinate_keys(ds, cfg.coordinates, state)
        train = (paper_split(ds, dtype, device) if cfg.paper_table
                 else load_split(ds, "train", keys, dtype, device, trajectories=subset))
        val = load_split(ds, "val", keys, dtype, device, trajectories=val_subset)
    if cfg.rollout_steps >= train.x.shape[1]:
        raise ValueError(f"rollout_steps {cfg.rollout_steps} must be shorter than a trajectory "
                         f"({train.x.shape[1]} records)")
    provenance = ds.trained_on(keys, coords)
    return TrainingData(ds=ds, keys=keys, train=train, val=val, dt=ds.dt,
                        val_steps=max(1, round(cfg.val_horizon_s / ds.dt)), provenance=provenance)


def resolve_start(cfg: TrainConfig, train: Trajectories, dt: float | None = None) -> Init:
    """``auto`` takes the least-squares start where the training split can fit it, else the random
    one with nothing held (held parameters are those of the least-squares start only). From observations
    it fits the observed angles' weak form (``learners.weak_form_least_squares_init``), no recorded rate,
    whose bumps need unforced stretches of their width at the record interval ``dt`` (s).

    Raises:
        ValueError: ``least_squares`` asked of a split that cannot fit it.
    """
    if cfg.init == "random":
        return Init(cfg.init, cfg.hold)
    if cfg.observed:
        if dt is None:
            raise ValueError("resolve_start from observations needs the record interval dt")
        shortfall = learners.weak_form_shortfall(train.u.cpu().numpy(), dt)
    else:
        shortfall = learners.unforced_shortfall(train.u.reshape(-1, train.u.shape[-1]).cpu().numpy())
    if shortfall is None:
        return Init("least_squares", cfg.hold)
    if cfg.init == "least_squares":
        raise ValueError(f"{shortfall}: train with --init random or --init auto")
    return Init("random", (), reason=f"--init auto: {shortfall}; started at random, nothing held")


def learner_config(cfg: TrainConfig, ds: Dataset, train: Trajectories, start: Init) -> learners.LearnerConfig:
    """Architecture, scales (from the training split) and, for the physical family, its mechanism's topology.

    Every ``LearnerConfig`` field that ``TrainConfig`` also has (the architecture: widths,
    activation, integrator and the structural options) is taken from it by name.
    """
    n, m = train.n, train.u.shape[-1]
    flat = lambda t: t.reshape(-1, t.shape[-1]).cpu().numpy()  # noqa: E731
    x, xd, u = flat(train.x), flat(train.xdot), flat(train.u)
    scales = learners.fit_scales(x[:, :n], x[:, n:], u, xd[:, :n], xd[:, n:], ds.dt)
    shared = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(learners.LearnerConfig)
              if f.name in TRAIN_FIELDS}
    extra: dict[str, Any] = {}
    if learners.LEARNERS[cfg.kind].topology:
        mj = from_xml(ds.model_xml)
        names = joint_names(mj)
        extra["couplings"] = tuple((names.index(c.joint_i), names.index(c.joint_j)) for c in model_couplings(mj))
        if n != len(names):
            if not ds.has("constraint_matrix"):
                raise DatasetError(f"{ds.path}: the physical model needs an affine joint equality (constraint_matrix)")
            extra["constraint_matrix"] = ds.root("constraint_matrix").tolist()
    extra["momentum_map"] = cfg.observed
    lcfg = learners.LearnerConfig(n=n, m=m, scales=scales, **shared, **extra)
    if start.init == "least_squares" and cfg.observed:  # the observed angles alone
        lcfg = dataclasses.replace(lcfg, physical_init=learners.weak_form_least_squares_init(
            lcfg, train.q_obs.cpu().numpy(), train.u.cpu().numpy(), ds.dt))
    elif start.init == "least_squares":
        lcfg = dataclasses.replace(lcfg, physical_init=learners.least_squares_init(lcfg, x, xd, u))
    if start.init == "least_squares" and lcfg.integrator == "rk4":
        # The held mechanics can decay faster than a record (a fingertip's damping over its inertia): one
        # RK4 step per record then grows every rollout without bound, so the start takes the substeps it needs.
        lcfg = dataclasses.replace(lcfg, substeps=learners.stable_substeps(lcfg, ds.dt))
    return lcfg
