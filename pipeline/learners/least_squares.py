"""A starting point for ``physical`` fitted to the training data by linear least squares.

The physical model is linear in its parameters, so its equations, written on the recorded
samples, are a linear regression (equation-error identification, as for rigid-body inverse
dynamics: Atkeson, An and Hollerbach 1986):

- p = A^T diag(J) A q' on every sample gives J;
- p' = -A^T K A q - A^T D A q' (+ f) on the unforced samples (every control 0) gives K, B, k, b
  (and the constant force f): the unknown input map G(q) u drops out there, where its moment arms
  would otherwise trade off against the springs (the data's u and q are correlated).

Where only angles are observed (``weak_form_least_squares_init``), no p is there to fix J and no rate
to regress on: the unforced equations, integrated against bumps so that no derivative of the noisy
angles is taken, give every parameter up to one common scale, which is set where the random start
puts J.

Only the training split's states, rates and controls enter; no value comes from the MJCF.
Parameters the data cannot separate (those an equality ties together) come out at the
least-norm solution, and a value at or below zero is raised to a small positive floor, since
the model keeps them positive; gradient training then refines all of them.

The fitted mechanics can be faster than the record interval (a light link's damping over its
inertia): ``stable_substeps`` gives the RK4 substeps under which the start's rollouts decay as
the mechanism's do.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from pipeline.learners.config import PASSIVE, LearnerConfig, physical_values
from pipeline.learners.physical import coupled_matrix, incidence_matrix, reduce, reference_values

MIN_UNFORCED = 100  # unforced samples needed to fit the springs and dampers without G
_MAX_ROWS = 20_000  # samples per regression (evenly spaced): the design stays a few hundred MB at most
_FLOOR = 1e-3  # non-positive values start at this fraction of the largest of their kind
MAX_EXTRA_SUBSTEPS = 64
# The weak form's bump, in seconds: long against the encoders' noise, which it averages, and short against
# the free responses it must fit inside.
WEAK_FORM_WINDOW_S = 0.4
# phi = (1 - s^2)^6 on s in [-1, 1]: phi and phi' vanish at the ends (no boundary term is left), and phi'' with
# its first three derivatives, so the sums over records integrate phi'' q to a few 1e-6 (with a power of 3, to 5 %).
BUMP_POWER = 6  # stable_substeps' search: past this, the cost of a rollout step outweighs the start


def _design(v: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """(N * n, D): column d holds directions[d] * (directions[d] . v) for each sample (row-major)."""
    return (np.einsum("sn,dn->sd", v, directions)[:, None, :] * directions.T[None]).reshape(-1, len(directions))


def _thin(rows: np.ndarray) -> np.ndarray:
    step = max(1, int(np.ceil(len(rows) / _MAX_ROWS)))
    return rows[::step]


def _positive(values: np.ndarray) -> list[float]:
    floor = _FLOOR * float(np.max(np.abs(values))) if values.size and np.any(values != 0) else 1e-6
    return [float(v) for v in np.maximum(values, floor)]


def unforced_shortfall(u: np.ndarray) -> str | None:
    """Why the least-squares start cannot be fitted to samples under controls ``u`` (N, m), or None."""
    count = int(np.all(np.asarray(u) == 0, axis=-1).sum())
    if count >= MIN_UNFORCED:
        return None
    return (f"the least-squares start needs at least {MIN_UNFORCED} unforced samples (every control 0, as in free "
            f"responses) to fit the springs without the input map; the training split has {count}")


def least_squares_init(config: LearnerConfig, x: np.ndarray, xdot: np.ndarray,
                       u: np.ndarray) -> dict[str, tuple[float, ...]]:
    """Initial physical parameters (``LearnerConfig.physical_init`` form) from training samples.

    Args:
        config: the physical learner's config (its constraint matrix, couplings, ``constant_force``).
        x: (N, 2n) states (q, p) in the learner's coordinates (rad, N m s/rad).
        xdot: (N, 2n) their rates (q', p').
        u: (N, m) controls.

    Returns:
        ``J``, ``K``, ``B`` per full joint, ``k``, ``b`` per coupling, and ``f`` (n) with
        ``constant_force``, in physical units.

    Raises:
        ValueError: fewer than ``MIN_UNFORCED`` unforced samples, or non-finite data.
    """
    n, n_full = config.n, config.n_full
    x, xdot, u = (np.asarray(a, dtype=np.float64) for a in (x, xdot, u))
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(xdot)) and np.all(np.isfinite(u))):
        raise ValueError("least-squares initialisation needs finite training data")
    a = np.eye(n) if config.constraint_matrix is None else np.asarray(config.constraint_matrix, dtype=np.float64)
    c = incidence_matrix(config.couplings, n_full).numpy()
    joints, stretches = a, c @ a  # (n_full, n) rows A_i, (n_couplings, n) rows (e_j - e_i)^T A
    q, p, qdot, pdot = x[:, :n], x[:, n:], xdot[:, :n], xdot[:, n:]

    every = _thin(np.arange(len(x)))
    inertia, *_ = np.linalg.lstsq(_design(qdot[every], joints), p[every].reshape(-1), rcond=None)

    shortfall = unforced_shortfall(u)
    if shortfall is not None:
        raise ValueError(f"{shortfall}: train with --init random or --init auto")
    unforced = np.flatnonzero(np.all(u == 0, axis=-1))
    rows = _thin(unforced)
    directions = np.concatenate([joints, stretches])
    columns = [_design(q[rows], directions), _design(qdot[rows], directions)]
    if config.constant_force:  # p' = ... + f: an intercept per coordinate (minus sign: the columns fit -p')
        columns.append(-np.tile(np.eye(n), (len(rows), 1)))
    solution, *_ = np.linalg.lstsq(np.concatenate(columns, axis=1), -pdot[rows].reshape(-1), rcond=None)
    d = len(directions)
    stiffness, damping = solution[:d], solution[d:2 * d]
    coupled = bool(config.couplings)
    return physical_values(inertia=_positive(inertia), stiffness=_positive(stiffness[:n_full]),
                           damping=_positive(damping[:n_full]),
                           coupling_stiffness=_positive(stiffness[n_full:]) if coupled else (),
                           coupling_damping=_positive(damping[n_full:]) if coupled else (),
                           force=solution[2 * d:] if config.constant_force else None)


def _unforced_runs(u: np.ndarray, width: int) -> list[tuple[int, int, int]]:
    """(trajectory, first record, end) of every run of at least ``width`` unforced records (every control 0) of
    (N, T, m) controls."""
    out = []
    for i, free in enumerate(np.all(np.asarray(u) == 0, axis=-1)):
        edges = np.flatnonzero(np.diff(np.concatenate([[0], free.astype(np.int8), [0]])))
        out.extend((i, lo, hi) for lo, hi in zip(edges[::2], edges[1::2], strict=True) if hi - lo >= width)
    return out


def noise_sigma(q: np.ndarray) -> np.ndarray:
    """(n,) the white noise of (N, T, n) angles, from their third differences, in which a motion resolved by its
    records barely shows (variance 20 sigma^2 for white noise; a median, robust to the motion's spikes)."""
    third = np.diff(np.asarray(q, dtype=np.float64), n=3, axis=-2).reshape(-1, q.shape[-1])
    return 1.4826 * np.median(np.abs(third - np.median(third, axis=0)), axis=0) / np.sqrt(20.0)


def weak_form_width(dt: float) -> int:
    """Records of the weak form's bump: ``WEAK_FORM_WINDOW_S`` at the record interval ``dt``, odd, at least 9."""
    return max(9, 2 * round(WEAK_FORM_WINDOW_S / dt / 2) + 1)


def weak_form_shortfall(u: np.ndarray, dt: float) -> str | None:
    """Why the weak-form start cannot be fitted to trajectories under controls ``u`` (N, T, m), or None."""
    width = weak_form_width(dt)
    count = sum(hi - lo for _, lo, hi in _unforced_runs(u, width))
    if count >= MIN_UNFORCED:
        return None
    return (f"the least-squares start needs at least {MIN_UNFORCED} unforced samples (every control 0, as in free "
            f"responses) in stretches of {width} records; the training split has {count}")


def weak_form_least_squares_init(config: LearnerConfig, q: np.ndarray, u: np.ndarray, dt: float, *,
                                 width: int | None = None, iterations: int = 200,
                                 snr: float = 10.0) -> dict[str, tuple[float, ...]]:
    """Initial physical parameters from angles alone, where no rate or momentum is recorded (observed q).

    On an unforced stretch the reduced equations read M q'' + D q' + K q - f = 0 with the constant
    M = A^T diag(J) A, K and D of ``physical``. Multiplied by a bump phi(t) that vanishes with its slope at both
    ends of a window and integrated by parts twice, they need no derivative of the data (the weak form, or
    modulating functions):

        M int(phi'' q) - D int(phi' q) + K int(phi q) - f int(phi) = 0,

    so the encoders' noise is averaged, not differentiated. These equations fix the mechanics up to one common
    scale, and only the reduced matrices (an equality's joints share theirs): the fit minimises their residual,
    relative to trace(M), over the logarithms of J, K, B, k, b (positive by construction) and f, from the
    random start (1 in scaled units), so that what the data leaves free stays there; the common scale is then
    set where the random start puts it, trace(M) / n at the scales' unit of inertia
    (``physical.reference_values``).

    Args:
        config: the physical learner's config (its scales, constraint matrix, couplings, ``constant_force``).
        q: (N, T, n) angles of whole trajectories (rad).
        u: (N, T, m) their controls.
        dt: the record interval (s).
        width: records of the bump (default ``weak_form_width(dt)``).
        iterations: L-BFGS iterations at most.

    Returns:
        ``physical_init``'s form, as ``least_squares_init``.

    Raises:
        ValueError: too few unforced samples in stretches of the bump's width, or non-finite data.
    """
    q, u = np.asarray(q, dtype=np.float64), np.asarray(u, dtype=np.float64)
    n = config.n
    if q.ndim != 3 or u.ndim != 3 or q.shape[:2] != u.shape[:2] or q.shape[-1] != n:
        raise ValueError(f"expected q (N, T, {n}) and u (N, T, m) of whole trajectories, got {q.shape} and {u.shape}")
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(u))):
        raise ValueError("least-squares initialisation needs finite training data")
    width = weak_form_width(dt) if width is None else width
    shortfall = weak_form_shortfall(u, dt)
    if shortfall is not None:
        raise ValueError(f"{shortfall}: train with --init random or --init auto")
    return _fit_weak_form(config, _weak_form_moments(q, u, dt, width, snr), iterations)


@dataclasses.dataclass(frozen=True)
class _Moments:
    """The weak form's integrals over every unforced window (W of them), each (W, n): of phi'' q (``curved``),
    phi q (``plain``) and phi' q (``sloped``); int(phi) (``total``); which equations stand out of the noise
    (``measured``); and each coordinate's residual unit (``unit``, its RMS M q'')."""

    curved: torch.Tensor
    plain: torch.Tensor
    sloped: torch.Tensor
    total: float
    measured: torch.Tensor
    unit: torch.Tensor


def _weak_form_moments(q: np.ndarray, u: np.ndarray, dt: float, width: int, snr: float) -> _Moments:
    """The bump's moments of the angles over the unforced windows of ``width`` records (``_Moments``)."""
    n = q.shape[-1]
    windows = [(i, t) for i, lo, hi in _unforced_runs(u, width) for t in range(lo, hi - width + 1, max(1, width // 4))]
    windows = windows[:: max(1, int(np.ceil(len(windows) * n / _MAX_ROWS)))]
    half = (width - 1) / 2 * dt
    s, k = np.linspace(-1.0, 1.0, width), BUMP_POWER
    bump = (1 - s**2) ** k  # phi
    slope = -2 * k * s * (1 - s**2) ** (k - 1) / half
    curvature = (-2 * k * (1 - s**2) ** (k - 1) + 4 * k * (k - 1) * s**2 * (1 - s**2) ** (k - 2)) / half**2
    stretches = torch.tensor(np.stack([q[i, t : t + width] for i, t in windows]))  # (W, width, n)
    moment = lambda weight: dt * torch.einsum("w,kwn->kn", torch.tensor(weight), stretches)  # noqa: E731
    curved, plain, sloped = moment(curvature), moment(bump), moment(slope)
    # The equations where the motion stands out of the noise: elsewhere (a free response's tail) the noise
    # of int(phi'' q), which a fit cannot tell from motion, pulls the inertia it multiplies towards zero.
    noise = torch.tensor(noise_sigma(q) * dt * np.linalg.norm(curvature))
    return _Moments(curved=curved, plain=plain, sloped=sloped, total=dt * float(bump.sum()),
                    measured=curved.abs() >= snr * noise, unit=curved.square().mean(0).sqrt())


def _fit_weak_form(config: LearnerConfig, m: _Moments, iterations: int) -> dict[str, tuple[float, ...]]:
    """The physical parameters whose reduced matrices best zero the weak form's residual (L-BFGS over their
    logarithms), at the common scale the random start puts them."""
    n, n_full = config.n, config.n_full
    scales = config.scales
    refs = reference_values(*(torch.tensor(v, dtype=torch.float64) for v in (scales.q_scale, scales.p_scale,
                                                                             scales.t_scale)))
    a = torch.eye(n, dtype=torch.float64) if config.constraint_matrix is None else \
        torch.tensor(config.constraint_matrix, dtype=torch.float64)
    c = incidence_matrix(config.couplings, n_full)
    sizes = dict(zip(PASSIVE, (n_full, n_full, n_full, len(config.couplings), len(config.couplings)), strict=True))
    logs = {name: torch.zeros(size, dtype=torch.float64, requires_grad=True) for name, size in sizes.items()}
    force = torch.zeros(n, dtype=torch.float64, requires_grad=config.constant_force)
    inertia, stiffness, damping, coupling_stiffness, coupling_damping = PASSIVE

    def matrices() -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        v = {name: refs[name] * torch.exp(logs[name]) for name in PASSIVE}
        return v, {"M": reduce(torch.diag(v[inertia]), a),
                   "K": reduce(coupled_matrix(v[stiffness], v[coupling_stiffness], c), a),
                   "D": reduce(coupled_matrix(v[damping], v[coupling_damping], c), a)}

    def objective() -> torch.Tensor:
        _, mat = matrices()
        mean_inertia = torch.trace(mat["M"]) / n  # f in units of it: the residual is the same at every common scale
        residual = m.curved @ mat["M"].T - m.sloped @ mat["D"].T + m.plain @ mat["K"].T \
            - m.total * force * m.unit * mean_inertia
        return ((residual / mean_inertia / m.unit)[m.measured] ** 2).mean()

    trained = [*logs.values(), force] if config.constant_force else list(logs.values())
    solver = torch.optim.LBFGS(trained, lr=1.0, max_iter=iterations, line_search_fn="strong_wolfe",
                               tolerance_grad=1e-12, tolerance_change=1e-15)

    def closure() -> torch.Tensor:
        solver.zero_grad()
        loss = objective()
        loss.backward()
        return loss

    solver.step(closure)
    with torch.no_grad():
        values, mat = matrices()
        common = refs[inertia] * n / torch.trace(mat["M"])  # the scale the data leaves free, where the random start is
        f = force * m.unit * torch.trace(mat["M"]) / n * common  # back to a force, at the common scale
    out = {name: (values[name] * common).tolist() for name in PASSIVE if sizes[name]}
    coupled = bool(config.couplings)
    return physical_values(inertia=out[inertia], stiffness=out[stiffness], damping=out[damping],
                           coupling_stiffness=out[coupling_stiffness] if coupled else (),
                           coupling_damping=out[coupling_damping] if coupled else (),
                           force=f.tolist() if config.constant_force else None)


def _rk4_growth(z: np.ndarray) -> np.ndarray:
    """|R(z)| of one classical RK4 step on x' = lambda x, z = lambda h."""
    return np.abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)


def stable_substeps(config: LearnerConfig, dt: float) -> int:
    """The fewest RK4 substeps over ``dt`` (at least ``config.substeps``) under which the linear part of
    ``config.physical_init`` decays in a rollout, as it does in continuous time.

    The field's linearisation in (q, p) is [[0, M^-1], [-K, -D M^-1]] with the reduced matrices; with
    positive J, K, B, k, b its eigenvalues lie in the left half-plane, so enough substeps always do.
    """
    values = {name: np.asarray(v, dtype=np.float64) for name, v in config.physical_init}
    inertia, stiffness, damping, coupling_stiffness, coupling_damping = PASSIVE
    n, n_full = config.n, config.n_full
    a = np.eye(n) if config.constraint_matrix is None else np.asarray(config.constraint_matrix, dtype=np.float64)
    c = incidence_matrix(config.couplings, n_full).numpy()
    weights = lambda name: values.get(name, np.zeros(len(config.couplings)))  # noqa: E731
    mass = a.T @ np.diag(values[inertia]) @ a
    spring = a.T @ (np.diag(values[stiffness]) + c.T @ np.diag(weights(coupling_stiffness)) @ c) @ a
    damper = a.T @ (np.diag(values[damping]) + c.T @ np.diag(weights(coupling_damping)) @ c) @ a
    minv = np.linalg.inv(mass)
    field = np.block([[np.zeros((n, n)), minv], [-spring, -damper @ minv]])
    eigenvalues = np.linalg.eigvals(field)
    for substeps in range(config.substeps, config.substeps + MAX_EXTRA_SUBSTEPS + 1):
        if not np.any(_rk4_growth(eigenvalues * dt / substeps) > 1):
            return substeps
    return config.substeps  # a mode that grows in continuous time (rounding about a zero one): no step count helps
