"""The ``sysid`` rung as a run folder: a prior MJCF fitted to a dataset (``sysid.fit``), written as any
learner's run, so that the evaluation, the replay and the benchmark read it as they read the others.

Its ``checkpoint.pt`` holds the fitted MJCF text (and the prior's), not weights: its rollouts are
MuJoCo's own (``rollout``). ``run.json`` holds every fitted parameter with its 95 % interval and the
flags on those the data does not identify, what was held and why, the solver's status (a fit that
stopped on its iteration budget says so, and competes as it is) and the objective per iteration as
its history.
"""

from __future__ import annotations

import dataclasses
import hashlib
import time
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from pipeline.codepaths import code_paths
from pipeline.data import sensors
from pipeline.data.dataset import Dataset, coordinates
from pipeline.sim import constraints, simulate
from pipeline.sim.models import actuator_names, couplings, from_xml, joint_names, tendon_names
from pipeline.training.checkpoint import CHECKPOINT, LAST, RUN_JSON, load_checkpoint, save_checkpoint, write_record
from pipeline.training.sysid import SysidConfig, fit

KIND = "sysid"
FAMILY = "mjcf"  # given the nominal MJCF: the white-box rung


def available() -> bool:
    """Whether the ``sysid`` extra is installed (``mujoco.sysid`` imports without it, but exports nothing)."""
    try:
        from mujoco import sysid
    except ImportError:
        return False
    return hasattr(sysid, "optimize")


def mismatch(prior: mujoco.MjModel, model: mujoco.MjModel) -> str | None:
    """The first difference between a prior's joints, tendons and actuators and a dataset model's, or None."""
    for what, names in (("joints", joint_names), ("tendons", tendon_names), ("actuators", actuator_names)):
        a, b = names(prior), names(model)
        if len(a) != len(b):
            return f"the prior has {len(a)} {what}, the dataset's model {len(b)} ({b})"
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            if x != y:
                return f"the prior's {what[:-1]} {k} is {x!r}, the dataset's model's {y!r}"
    return None


def prior_xml(prior: str | Path, ds: Dataset) -> str:
    """The MJCF text a prior names: a sysid run folder's fitted MJCF, or an MJCF file; checked to have the
    dataset's joints, tendons and actuators.

    Raises:
        ValueError: no such file or run folder, a run folder of another learner, or a prior that does not fit.
    """
    path = Path(prior)
    if path.is_dir():
        payload = load_checkpoint(path / CHECKPOINT)
        if payload.get("kind") != KIND:
            raise ValueError(f"--prior {path}: not a sysid run folder (its checkpoint holds no fitted MJCF)")
        xml = payload["xml"]
    elif path.is_file():
        xml = path.read_text()
    else:
        raise ValueError(f"--prior {path}: no such MJCF file or sysid run folder")
    try:
        mj = mujoco.MjSpec.from_string(xml).compile()
    except ValueError as err:
        raise ValueError(f"--prior {path}: not a loadable MJCF ({' '.join(str(err).split())[:120]})") from err
    different = mismatch(mj, from_xml(ds.model_xml))
    if different:
        raise ValueError(f"--prior {path} does not fit {ds.path}: {different}")
    return xml


def physical_start(xml: str, constraint: np.ndarray | None) -> dict[str, tuple[float, ...]]:
    """``physical``'s parameters read from an MJCF at its reference pose (qpos0, at rest), in physical units:

    J the mass matrix's diagonal (armature and the links' inertia there), K and B the joints' stiffness
    and damping, k and b the coupling tendons' (in ``models.couplings`` order), G = A^T dtau/du the
    actuators' generalised force per unit control and f = -A^T (gravity's generalised force), reduced
    by the constraint matrix A (q_full = A q) where given. What this form cannot hold (off-diagonal
    inertia, its and gravity's change with q, friction, slack) is left to the residual's correction.
    """
    mj = from_xml(xml)
    mj.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CLAMPCTRL  # a unit control on either side of its range
    d = mujoco.MjData(mj)
    mujoco.mj_forward(mj, d)
    mass = np.zeros((mj.nv, mj.nv))
    mujoco.mj_fullM(mj, d, mass)
    gravity = -d.qfrc_bias.copy()  # at rest: gravity's generalised force alone
    gains = np.zeros((mj.nv, mj.nu))
    for j in range(mj.nu):
        d.ctrl[:] = 0
        d.ctrl[j] = 1.0
        mujoco.mj_forward(mj, d)
        gains[:, j] = d.qfrc_actuator
    a = np.eye(mj.nv) if constraint is None else np.asarray(constraint)
    joints = [mj.jnt_dofadr[j] for j in range(mj.njnt)]
    tiny = 1e-12  # physical's parameters are positive (log-parametrised): a term the MJCF lacks starts at ~0
    cs = couplings(mj)
    return {"J": tuple(np.maximum(np.diag(mass)[joints], tiny)),
            "K": tuple(np.maximum(mj.jnt_stiffness, tiny)), "B": tuple(np.maximum(mj.dof_damping[joints], tiny)),
            "k": tuple(max(c.stiffness, tiny) for c in cs), "b": tuple(max(c.damping, tiny) for c in cs),
            "G": tuple((a.T @ gains).ravel()), "f": tuple(a.T @ gravity)}


def _rollout_rmse(xml: str, ds: Dataset, cfg: SysidConfig, trajectories: int, steps: int) -> float:
    """The fitted model's q RMSE over ``steps`` records of the first validation trajectories, started as the
    evaluation starts it (from the estimate at the window's end, against the observed q; or exactly)."""
    mj = from_xml(xml)
    n = min(trajectories, ds.trajectories("val"))
    if cfg.observations == "q":
        a = ds.read("val", ["q_obs", "ctrl_obs"], trajectories=slice(0, n))
        t0 = sensors.STATE_WINDOW - 1
        q0, v0 = sensors.estimate_state(a["q_obs"][:, : t0 + 1], ds.dt, at=t0)
        target, ctrl = a["q_obs"], a["ctrl_obs"]
    else:
        a = ds.read("val", ["q", "qdot", "ctrl"], trajectories=slice(0, n))
        t0, q0, v0, target, ctrl = 0, a["q"][:, 0], a["qdot"][:, 0], a["q"], a["ctrl"]
    steps = min(steps, target.shape[1] - 1 - t0)
    q, _ = rollout(mj, q0, v0, ctrl[:, t0 : t0 + steps + 1], int(ds.attrs["record_every"]))
    return float(np.sqrt(np.mean((q[:, 1:] - target[:, t0 + 1 : t0 + steps + 1]) ** 2)))


def rollout(mj: mujoco.MjModel, qpos0: np.ndarray, qvel0: np.ndarray, ctrl: np.ndarray,
            record_every: int) -> tuple[np.ndarray, np.ndarray]:
    """(q, q') of every joint, each (N, T, nq), of a model from (N, nq), (N, nv) states (projected onto its
    equalities) under (N, T, nu) controls, each held to the next record."""
    qpos0, qvel0 = constraints.project(mj, constraints.reduction(mj), qpos0, qvel0)
    states = simulate.rollout_records(mj, simulate.initial_states(mj, qpos0, qvel0), ctrl, record_every)
    layout = simulate.state_layout(mj)
    return states[..., slice(*layout["qpos"])], states[..., slice(*layout["qvel"])]


def train_sysid(cfg: SysidConfig, data_path: Path, out_dir: Path, *, prior: Path | None = None,
                val_trajectories: int = 16, val_horizon_s: float = 1.0) -> dict[str, Any]:
    """Fits the prior (the dataset's own model without one: the oracle case) and writes its run folder.

    Returns:
        The run record (also in ``run.json``).

    Raises:
        ValueError: a prior whose joints, tendons or actuators are not the dataset's, or the extra missing.
        DatasetError: observations asked of a file without them.
    """
    if not available():
        raise ValueError("the sysid learner needs mujoco.sysid: pip install -e '.[sysid]'")
    with Dataset(data_path) as ds:
        ds.check_finite()
        xml = ds.model_xml if prior is None else prior_xml(prior, ds)
        t_start = time.perf_counter()
        result = fit(xml, ds, cfg)
        coords = coordinates(ds)
        read = (["q_obs", "ctrl_obs"] if cfg.observations == "q" else ["q", "qdot", "ctrl"])
        provenance = {**ds.provenance(), "coordinates": read, "coordinate_system": coords.to_dict()}
        learner_config = {"n": len(coords.joints), "m": len(ds.attrs["actuator_names"])}
        val = _rollout_rmse(result.xml, ds, cfg, val_trajectories, max(1, round(val_horizon_s / ds.dt)))
    train_config = {"kind": KIND, **dataclasses.asdict(cfg), "prior": None if prior is None else str(prior),
                    "prior_sha256": hashlib.sha256(xml.encode()).hexdigest(),
                    "val_trajectories": val_trajectories, "val_horizon_s": val_horizon_s, "preset": None}
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / RUN_JSON).unlink(missing_ok=True)  # the old record must not outlive the old fit
    (out_dir / LAST).unlink(missing_ok=True)
    save_checkpoint(out_dir / CHECKPOINT, {"kind": KIND, "xml": result.xml, "prior_xml": xml,
                                           "train_config": train_config, "learner_config": learner_config,
                                           "dataset": provenance})
    history = [{"epoch": i, "train_loss": value} for i, value in enumerate(result.objective)]
    best = {"epoch": max(0, len(history) - 1), "val_rollout_rmse": val}
    stopped = ("converged" if result.converged else "not converged") + f" after {result.iterations} iterations " \
              f"({result.status})"
    run = {"train_config": train_config, "learner_config": learner_config, "dataset": provenance,
           "code_paths": code_paths(), "mujoco": mujoco.__version__, "history": history, "best": best,
           "stopped": stopped, "seconds": time.perf_counter() - t_start, "final": history[-1] if history else None,
           "fit": {"parameters": [dataclasses.asdict(p) for p in result.parameters],
                   "held": [dataclasses.asdict(h) for h in result.held], "trajectories": result.trajectories,
                   "observations": result.observations, "iterations": result.iterations, "status": result.status,
                   "converged": result.converged, "rms_residual": result.rms_residual,
                   "seconds": result.seconds}}
    write_record(out_dir, run)
    return run
