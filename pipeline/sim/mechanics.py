"""One wrapper over a compiled model: M(q), momenta, energies and the (q, p) <-> (qpos, qvel) map.

All quantities are MuJoCo's own: the mass matrix includes armature, the potential energy is
gravity plus joint and tendon springs (``d.energy[0]``), the kinetic energy 1/2 q'^T M(q) q'
(``d.energy[1]``). Constraint and actuator energy are not counted.

States in a learner's coordinates are (q, p): either all joints with p = M(q) q', or, for a
model with joint equalities, the independent coordinates q_ind with the reduced momentum
p_ind = J^T M J q'_ind (``pipeline.sim.constraints``). ``Mechanics`` maps both to MuJoCo's qpos and
qvel, and evaluates energies and port powers there.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from pipeline.sim import constraints
from pipeline.sim.models import joint_names, movable_joints, with_energy

STATE_LIMIT = 1e8  # predicted |q| or |p| beyond this is treated as diverged (MuJoCo is not asked)


def mass_is_constant(mj: mujoco.MjModel) -> bool:
    """True when M cannot depend on q: every dof moves its body straight from a static parent.

    Then each dof's body rotates or slides about a fixed axis alone, so its inertia about that
    axis, and every off-diagonal term (zero), is configuration independent.
    """
    return bool(np.all(mj.dof_parentid == -1))


def mass_at(mj: mujoco.MjModel, data: mujoco.MjData, qpos: np.ndarray, out: np.ndarray) -> None:
    """Dense M(qpos) (nv, nv) into ``out`` with only the position stages M depends on.

    Leaves ``data`` at ``qpos`` with its position stages current (velocities untouched).
    """
    data.qpos[:] = qpos
    mujoco.mj_kinematics(mj, data)
    mujoco.mj_comPos(mj, data)
    mujoco.mj_crb(mj, data)
    mujoco.mj_fullM(mj, data, out)


@dataclasses.dataclass(frozen=True)
class Energies:
    """MuJoCo's energies along a trajectory.

    Attributes:
        potential: (T,) gravity plus joint and tendon spring energy (J), MuJoCo's ``energy[0]``.
        kinetic: (T,) 1/2 q'^T M(q) q' (J), or None when no velocities were given.
    """

    potential: np.ndarray
    kinetic: np.ndarray | None

    @property
    def total(self) -> np.ndarray | None:
        """(T,) kinetic plus potential energy (J), or None without velocities."""
        return None if self.kinetic is None else self.kinetic + self.potential

    def term(self, name: str) -> np.ndarray | None:
        """``potential``, ``kinetic`` or ``total`` by name."""
        return {"potential": self.potential, "kinetic": self.kinetic, "total": self.total}[name]


@dataclasses.dataclass(frozen=True)
class Motion:
    """States in a learner's coordinates with MuJoCo's energy and power at each, all (N, T[, n])."""

    q: np.ndarray  # rad
    p: np.ndarray  # N m s
    kinetic: np.ndarray  # J
    potential: np.ndarray  # J (gravity and springs)
    power_in: np.ndarray  # W, q'^T qfrc_actuator
    power_out: np.ndarray  # W, q'^T B q' = -q'^T qfrc_damper (joint and tendon dampers)

    @property
    def total(self) -> np.ndarray:
        return self.kinetic + self.potential


class Mechanics:
    """MuJoCo's mechanics of one compiled model, at states given as qpos/qvel or as (q, p).

    Args:
        mj: the compiled model. Energies are enabled on a copy when it does not compute them.
        reduced: (q, p) are the independent coordinates and reduced momenta (when the model has
            joint equalities; ignored otherwise).

    Attributes:
        mj: the model (with energies); data: its scratch ``MjData``.
        movable: hinge and slide joint ids; red: its joint equalities; reduced: as given, and
            False for a model without equalities.
    """

    def __init__(self, mj: mujoco.MjModel, *, reduced: bool = False):
        self.mj = with_energy(mj)
        self.data = mujoco.MjData(self.mj)
        self.movable = movable_joints(self.mj)
        self.red = constraints.reduction(self.mj)
        self.reduced = reduced and not self.red.is_trivial
        self.constant_mass = mass_is_constant(self.mj)

    # The current state of ``data``.

    def set_state(self, qpos: np.ndarray, qvel: np.ndarray, ctrl: np.ndarray | None = None) -> None:
        """Writes (qpos, qvel[, ctrl]) into ``data`` and runs ``mj_forward``, so that derived fields are current."""
        self.data.qpos[:], self.data.qvel[:] = qpos, qvel
        if ctrl is not None and self.mj.nu:
            self.data.ctrl[:] = ctrl
        mujoco.mj_forward(self.mj, self.data)

    def mass_matrix(self) -> np.ndarray:
        """Dense joint-space inertia M(q) (nv, nv), kg m^2, armature included, at the current state."""
        out = np.zeros((self.mj.nv, self.mj.nv))
        mujoco.mj_fullM(self.mj, self.data, out)
        return out

    def momentum(self) -> np.ndarray:
        """Canonical momentum p = M(q) q' (nv,), N m s for hinges, at the current state."""
        out = np.zeros(self.mj.nv)
        mujoco.mj_mulM(self.mj, self.data, out, self.data.qvel)
        return out

    def kinetic_energy(self) -> float:
        """1/2 q'^T M(q) q' (J) at the current state."""
        return float(0.5 * self.data.qvel @ self.momentum())

    def potential_energy(self) -> float:
        """Gravity plus joint and tendon spring energy (J), MuJoCo's ``energy[0]``, at the current state."""
        return float(self.data.energy[0])

    def total_energy(self) -> float:
        """Kinetic plus potential energy (J) at the current state."""
        return self.kinetic_energy() + self.potential_energy()

    def by_name(self, values: np.ndarray) -> dict[str, float]:
        """Labels a per-dof vector (such as ``momentum``) with the movable joints' names."""
        values = np.asarray(values)
        if values.shape != (self.mj.nv,):
            raise ValueError(f"expected a vector of shape ({self.mj.nv},), got {values.shape}")
        names = joint_names(self.mj)
        return {names[j]: float(values[self.mj.jnt_dofadr[j]]) for j in self.movable}

    # Batched over states.

    def masses(self, qpos: np.ndarray) -> np.ndarray:
        """(S, nv, nv) M(qpos) of (S, nq) joint positions; only the position stages are computed."""
        mj = self.mj
        out = np.empty((len(qpos), mj.nv, mj.nv))
        for s in range(min(1, len(qpos)) if self.constant_mass else len(qpos)):
            mass_at(mj, self.data, qpos[s], out[s])
        if self.constant_mass and len(qpos):
            out[1:] = out[0]
        return out

    def energies(self, qpos: np.ndarray, qvel: np.ndarray | None = None) -> Energies:
        """MuJoCo's potential and (with velocities) kinetic energy at each row, read after ``mj_forward``.

        Rows where q (or q') is not finite, such as a diverged learner's, give NaN rather than
        being fed to MuJoCo.

        Args:
            qpos: (T, nq) joint positions; qvel: (T, nv) velocities, or None for potential energy only.
        """
        steps = len(qpos)
        potential = np.full(steps, np.nan)
        kinetic = None if qvel is None else np.full(steps, np.nan)
        zero = np.zeros(self.mj.nv)
        for k in range(steps):
            velocity = zero if qvel is None else qvel[k]
            if not (np.all(np.isfinite(qpos[k])) and np.all(np.isfinite(velocity))):
                continue
            self.set_state(qpos[k], velocity)
            potential[k] = self.potential_energy()
            if kinetic is not None:
                kinetic[k] = self.kinetic_energy()
        return Energies(potential=potential, kinetic=kinetic)

    # The learners' coordinates (hinge and slide joints only: nq == nv, one coordinate per joint).

    def _require_movable(self) -> None:
        if self.mj.nq != self.mj.nv or len(self.movable) != self.mj.njnt:
            raise ValueError("(q, p) coordinates support hinge and slide joints only (nq == nv)")

    def qpos(self, q: np.ndarray) -> np.ndarray:
        """(S, n) coordinates -> (S, nq) joint positions on the equality manifold."""
        self._require_movable()
        if not self.reduced:
            return np.array(q, dtype=float)
        return constraints.embed(self.mj, self.red, q)

    def full_state(self, q: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(S, n) coordinates and momenta -> (S, nq) qpos and (S, nv) qvel (rad, rad/s).

        In independent coordinates qpos = phi(q_ind) and qvel = J (J^T M J)^-1 p_ind with
        J = d qpos / d q_ind and M = M(qpos); in full coordinates qvel = M(q)^-1 p.
        """
        qpos = self.qpos(q)
        mass = self.masses(qpos)
        if not self.reduced:
            return qpos, np.linalg.solve(mass, p[..., None])[..., 0]
        jac, _ = constraints.jacobian(self.mj, self.red, qpos, np.zeros((len(qpos), self.mj.nv)))
        reduced_mass = np.einsum("sji,sjk,skl->sil", jac, mass, jac)
        v_ind = np.linalg.solve(reduced_mass, p[..., None])
        return qpos, (jac @ v_ind)[..., 0]

    def velocity_state(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(S, n) coordinates and their velocities -> (S, nq) qpos and (S, nv) qvel: qvel = J v."""
        qpos = self.qpos(q)
        if not self.reduced:
            return qpos, np.array(v, dtype=float)
        jac, _ = constraints.jacobian(self.mj, self.red, qpos, np.zeros((len(qpos), self.mj.nv)))
        return qpos, np.einsum("sij,sj->si", jac, v)

    def momenta(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(S, n) coordinates and their velocities -> (S, n) momenta: M(q) v, or J^T M J v reduced."""
        qpos, qvel = self.velocity_state(q, v)
        p = np.einsum("sij,sj->si", self.masses(qpos), qvel)
        if not self.reduced:
            return p
        jac, _ = constraints.jacobian(self.mj, self.red, qpos, np.zeros((len(qpos), self.mj.nv)))
        return np.einsum("sji,sj->si", jac, p)

    def motion(self, q: np.ndarray, p: np.ndarray, ctrl: np.ndarray) -> Motion:
        """Energies and port powers along (N, T, n) states under (N, T, m) recorded controls.

        The power at record t uses the mean of the controls held before and after t (ctrl[t-1]
        and ctrl[t]): the central difference of H at t spans both intervals, and the actuator
        force is linear in the control. States that are not finite or beyond ``STATE_LIMIT``
        (diverged) give NaN.
        """
        N, T, n = q.shape
        flat_q, flat_p = q.reshape(-1, n).astype(float), p.reshape(-1, n).astype(float)
        both = np.concatenate([flat_q, flat_p], axis=-1)
        valid = np.isfinite(both).all(-1) & (np.abs(both).max(-1, initial=0) < STATE_LIMIT)
        effective = ctrl.astype(float).copy()
        effective[:, 1:] = 0.5 * (ctrl[:, :-1] + ctrl[:, 1:])
        u = effective.reshape(N * T, -1)
        idx = np.flatnonzero(valid)
        qpos, qvel = self.full_state(flat_q[idx], flat_p[idx])
        mj, data, forward = self.mj, self.data, mujoco.mj_forward
        energy, actuator, damper = np.empty((len(idx), 2)), np.empty((len(idx), mj.nv)), np.empty((len(idx), mj.nv))
        # Views into data, bound once: this loop runs once per sample of every source.
        d_qpos, d_qvel, d_ctrl, d_energy = data.qpos, data.qvel, data.ctrl, data.energy
        d_actuator, d_damper = data.qfrc_actuator, data.qfrc_damper
        for k, s in enumerate(idx):
            d_qpos[:], d_qvel[:] = qpos[k], qvel[k]
            if mj.nu:
                d_ctrl[:] = u[s]
            forward(mj, data)
            energy[k], actuator[k], damper[k] = d_energy, d_actuator, d_damper
        out = np.full((4, N * T), np.nan)
        out[0, idx], out[1, idx] = energy[:, 1], energy[:, 0]
        out[2, idx] = np.einsum("kj,kj->k", qvel, actuator)
        out[3, idx] = -np.einsum("kj,kj->k", qvel, damper)
        kin, pot, pin, pout = (row.reshape(N, T) for row in out)
        return Motion(q=q, p=p, kinetic=kin, potential=pot, power_in=pin, power_out=pout)


def slowest_period(mj: mujoco.MjModel) -> float:
    """The longest natural period (s) of the model linearised about ``qpos0`` at rest.

    The stiffness is K = -d(qfrc_passive - qfrc_bias)/d qpos by central differences (joint and
    tendon springs, gravity), the inertia M(qpos0); the periods are 2 pi / w for the generalised
    eigenvalues w^2 of K v = w^2 M v. Modes without a restoring force (w = 0) have no period.

    Raises:
        ValueError: a model with joints other than hinges and slides, or without any restoring force.
    """
    mech = Mechanics(mj)
    mech._require_movable()
    mj, data = mech.mj, mech.data
    step = 1e-6  # rad: the springs are linear here, so only rounding limits the difference

    def force(qpos: np.ndarray) -> np.ndarray:
        mech.set_state(qpos, np.zeros(mj.nv))
        return data.qfrc_passive - data.qfrc_bias

    stiffness = np.empty((mj.nv, mj.nv))
    for i in range(mj.nv):
        shift = np.zeros(mj.nq)
        shift[i] = step
        stiffness[:, i] = -(force(mj.qpos0 + shift) - force(mj.qpos0 - shift)) / (2 * step)
    mass = mech.masses(mj.qpos0[None])[0]
    squared = np.linalg.eigvals(np.linalg.solve(mass, stiffness)).real
    positive = squared[squared > 1e-9 * max(float(np.abs(squared).max()), 1e-300)]
    if not len(positive):
        raise ValueError("the model has no restoring force (no spring or gravity stiffness): it has no natural period")
    return float(2 * np.pi / np.sqrt(positive.min()))
