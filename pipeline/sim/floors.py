"""MuJoCo's own floors for a learner: the model itself, rolled out from the same recorded initial
states under the same controls, with another integrator or from a slightly perturbed state. What
a perfect learner could still not beat: the integrator's error and the system's own sensitivity.
"""

from __future__ import annotations

import mujoco
import numpy as np

from pipeline.sim import constraints
from pipeline.sim.models import from_xml
from pipeline.sim.simulate import coordinates, initial_states, rollout_records

PERTURBATION = 1e-6  # rad and rad/s added to each independent coordinate for the sensitivity floor


def alternative_integrator(mj: mujoco.MjModel) -> mujoco.mjtIntegrator:
    """implicitfast for a model that uses RK4 (this project's), RK4 otherwise."""
    rk4 = mujoco.mjtIntegrator.mjINT_RK4
    return mujoco.mjtIntegrator.mjINT_IMPLICITFAST if int(mj.opt.integrator) == int(rk4) else rk4


def perturb(mj: mujoco.MjModel, qpos: np.ndarray, qvel: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray]:
    """Adds ``eps`` (rad, rad/s) to every independent joint, then sets dependent joints from the equalities."""
    red = constraints.reduction(mj)
    qpos, qvel = qpos.copy(), qvel.copy()
    qpos[:, mj.jnt_qposadr[red.independent]] += eps
    qvel[:, mj.jnt_dofadr[red.independent]] += eps
    return constraints.project(mj, red, qpos, qvel)


def mujoco_floor(xml: str, qpos0: np.ndarray, qvel0: np.ndarray, ctrl: np.ndarray, record_every: int, *,
                 reduced: bool, integrator: mujoco.mjtIntegrator | None = None, perturbation: float = 0.0,
                 threads: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(q, p), each (N, T, n), of MuJoCo itself from the same initial states and controls,
    optionally with another integrator or a perturbed initial state.

    Every trajectory starts cold (``rollout_records``' zero warm start), as the dataset's did, so
    the result does not depend on the thread count.

    Args:
        xml: the dataset's MJCF.
        qpos0, qvel0: (N, nq), (N, nv) the recorded initial states.
        ctrl: (N, T, nu) the recorded controls.
        record_every: simulation steps per record.
        reduced: in the independent coordinates of the joint equalities (q_ind, p_ind), else in
            every joint's (q, p).
        integrator: ``None`` keeps the model's.
        perturbation: added to each independent coordinate's qpos (rad) and qvel (rad/s).
        threads: rollout threads (0: one per core).
    """
    mj = from_xml(xml, integrator=integrator)
    if perturbation:
        qpos0, qvel0 = perturb(mj, qpos0, qvel0, perturbation)
    states = rollout_records(mj, initial_states(mj, qpos0, qvel0), ctrl, record_every, threads=threads)
    arrays = coordinates(mj, states, constraints.reduction(mj))
    return (arrays["q_ind"], arrays["p_ind"]) if reduced else (arrays["q"], arrays["p"])


def floor_rollouts(xml: str, qpos0: np.ndarray, qvel0: np.ndarray, ctrl: np.ndarray, record_every: int, *,
                   reduced: bool) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The two floors by name: MuJoCo (a) with another integrator, (b) from an initial state
    perturbed by ``PERTURBATION``: the error the system's own sensitivity allows."""
    alt = alternative_integrator(from_xml(xml))
    args = (xml, qpos0, qvel0, ctrl, record_every)
    return {f"mujoco_{alt.name.removeprefix('mjINT_').lower()}": mujoco_floor(*args, reduced=reduced, integrator=alt),
            f"mujoco_perturbed_{PERTURBATION:g}": mujoco_floor(*args, reduced=reduced, perturbation=PERTURBATION)}


def estimate_floor(xml: str, qpos0: np.ndarray, qvel0: np.ndarray, ctrl: np.ndarray, record_every: int, *,
                   reduced: bool) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """MuJoCo itself from a state estimated from observations: what the sensors' noise costs a perfect
    model. The estimate of the independent joints is kept; the equalities set the others."""
    mj = from_xml(xml)
    qpos0, qvel0 = constraints.project(mj, constraints.reduction(mj), qpos0, qvel0)
    return {"mujoco_from_estimate": mujoco_floor(xml, qpos0, qvel0, ctrl, record_every, reduced=reduced)}
