"""Initial states and control signals for ground-truth rollouts, as pure functions of an rng.

Controls are generated in normalised units s in [0, 1] per actuator and mapped into each
actuator's ``ctrlrange``, so they can never leave it. They change only at record instants
(piecewise constant between recorded samples), as the learned models will assume.

Every trajectory has one excitation kind:
- ``free``: random initial angles, zero velocity, zero control.
- ``free_velocity``: random initial angles and velocities, zero control.
- ``noise``: band-limited noise, a sum of sinusoids with frequencies up to a cutoff.
- ``chirp``: a sinusoid whose frequency sweeps linearly from f0 to f1.
- ``steps``: random levels held for random durations.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

EXCITATIONS = ("free", "free_velocity", "noise", "chirp", "steps")
FREE_EXCITATIONS = ("free", "free_velocity")  # no input: the only kinds a conservative dataset may hold
UNLIMITED_HALF_RANGE = np.pi / 2  # rad: the nominal range of a joint without limits


@dataclasses.dataclass(frozen=True)
class Band:
    """The region of state and control space a split samples from.

    ``amplitude`` bounds the initial state as a fraction of each joint's half range (L-inf over the
    independent joints); ``frequency`` bounds the control signals' content (Hz).
    """

    amplitude: tuple[float, float]
    frequency: tuple[float, float]


def joint_box(mj: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """Per-joint (mid, half) of the range in qpos coordinates; unlimited joints get +-pi/2."""
    mid, half = np.zeros(mj.njnt), np.full(mj.njnt, UNLIMITED_HALF_RANGE)
    for j in range(mj.njnt):
        if mj.jnt_limited[j]:
            lo, hi = mj.jnt_range[j]
            mid[j], half[j] = (lo + hi) / 2, (hi - lo) / 2
    return mid, half


def natural_frequency(mj: mujoco.MjModel) -> np.ndarray:
    """Per-dof sqrt(K_i / M_ii) (rad/s) at qpos0; 2 pi rad/s where a joint has no spring."""
    data = mujoco.MjData(mj)
    mujoco.mj_forward(mj, data)
    mass = np.zeros((mj.nv, mj.nv))
    mujoco.mj_fullM(mj, data, mass)
    diag = np.diag(mass)
    stiffness = np.zeros(mj.nv)
    for j in range(mj.njnt):
        stiffness[mj.jnt_dofadr[j]] = mj.jnt_stiffness[j]
    return np.where(stiffness > 0, np.sqrt(np.maximum(stiffness, 0) / diag), 2 * np.pi)


def initial_state(
    mj: mujoco.MjModel,
    rng: np.random.Generator,
    independent: np.ndarray,
    *,
    amplitude: float,
    with_velocity: bool,
    project,
) -> tuple[np.ndarray, np.ndarray]:
    """A random (qpos, qvel) on the equality manifold with L-inf amplitude exactly ``amplitude``.

    Args:
        independent: indices of the joints no equality determines (hinge/slide models: qpos index).
        amplitude: fraction of each independent joint's half range for the largest deviation.
        with_velocity: draw velocities too, scaled by each joint's natural frequency.
        project: callable (qpos, qvel) -> (qpos, qvel) that fills in the dependent joints.
    """
    mid, half = joint_box(mj)
    qpos = mj.qpos0.copy()
    qvel = np.zeros(mj.nv)
    direction = rng.uniform(-1.0, 1.0, len(independent))
    direction /= np.abs(direction).max()
    qadr = mj.jnt_qposadr[independent]
    qpos[qadr] = mid[independent] + amplitude * half[independent] * direction
    if with_velocity:
        vdir = rng.uniform(-1.0, 1.0, len(independent))
        vdir /= np.abs(vdir).max()
        dadr = mj.jnt_dofadr[independent]
        qvel[dadr] = amplitude * half[independent] * natural_frequency(mj)[dadr] * vdir
    return project(qpos, qvel)


def _to_range(mj: mujoco.MjModel, s: np.ndarray) -> np.ndarray:
    lo, hi = mj.actuator_ctrlrange[:, 0], mj.actuator_ctrlrange[:, 1]
    limited = mj.actuator_ctrllimited.astype(bool)
    lo = np.where(limited, lo, -1.0)  # unlimited actuators: +-1 in their own units
    hi = np.where(limited, hi, 1.0)
    return lo + (hi - lo) * np.clip(s, 0.0, 1.0)


def _level(rng: np.random.Generator, nu: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-actuator mean and depth of a signal in [0, 1]: mean +- depth stays inside."""
    mean = rng.uniform(0.2, 0.8, nu)
    depth = np.minimum(mean, 1 - mean) * rng.uniform(0.6, 1.0, nu)
    return mean, depth


def controls(
    mj: mujoco.MjModel, rng: np.random.Generator, kind: str, n: int, dt: float, band: Band
) -> tuple[np.ndarray, dict]:
    """Control sequence (n, nu) at the record interval ``dt`` (s), and its parameters.

    The parameters (JSON-serialisable) say what was drawn, so the trajectory can be audited.
    """
    nu = mj.nu
    t = dt * np.arange(n)
    params: dict = {"kind": kind}
    if kind in FREE_EXCITATIONS or nu == 0:
        # No input: zero control (a slack tendon), clipped into a range that may exclude zero.
        lo, hi = mj.actuator_ctrlrange[:, 0], mj.actuator_ctrlrange[:, 1]
        zero = np.where(mj.actuator_ctrllimited.astype(bool), np.clip(0.0, lo, hi), 0.0)
        return np.broadcast_to(zero, (n, nu)).copy(), params
    f_lo, f_hi = band.frequency
    mean, depth = _level(rng, nu)
    if kind == "noise":
        cutoff = rng.uniform(f_lo, f_hi)
        components = 8
        freqs = rng.uniform(0.0, cutoff, (components, nu))
        freqs[0] = cutoff  # the band's edge is always present, so a split's band is its content
        phases = rng.uniform(0, 2 * np.pi, (components, nu))
        amps = rng.uniform(0.2, 1.0, (components, nu))
        z = np.einsum("kj,tkj->tj", amps, np.sin(2 * np.pi * freqs[None] * t[:, None, None] + phases[None]))
        z /= np.abs(z).max(axis=0, keepdims=True) + 1e-12
        s = mean + depth * z
        params.update(cutoff_hz=cutoff, components=components, max_frequency_hz=float(freqs.max()))
    elif kind == "chirp":
        f0 = rng.uniform(0.05, 0.3, nu)
        f1 = rng.uniform(f_lo, f_hi, nu)
        duration = max(t[-1], dt)
        phase0 = rng.uniform(0, 2 * np.pi, nu)
        phase = 2 * np.pi * (f0 * t[:, None] + (f1 - f0) * t[:, None] ** 2 / (2 * duration)) + phase0
        s = mean + depth * np.sin(phase)
        params.update(f0_hz=f0.tolist(), f1_hz=f1.tolist(), max_frequency_hz=float(f1.max()))
    elif kind == "steps":
        # A step rate of f Hz means holds of 1/f s; the levels span the whole range.
        rate = rng.uniform(f_lo, f_hi)
        hold = max(1, round(1.0 / (rate * dt)))
        levels = rng.uniform(0.0, 1.0, (n // hold + 1, nu))
        s = np.repeat(levels, hold, axis=0)[:n]
        params.update(step_rate_hz=rate, hold_s=hold * dt, max_frequency_hz=rate)
    else:
        raise ValueError(f"unknown excitation kind {kind!r}: expected one of {EXCITATIONS}")
    params.update(mean=mean.tolist(), depth=depth.tolist())
    return _to_range(mj, s), params
