"""One-step integrators of an autonomous vector field (controls are held constant over a step).

Both are batched over leading dimensions and differentiable, so the same code serves evaluation
rollouts under ``torch.no_grad`` and multi-step training losses.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

Field = Callable[[torch.Tensor], torch.Tensor]

# Differentiable fixed-point applications after convergence; k of them make the state Jacobian
# exact to O((dt Lip f)^(k+1)) (see midpoint_step).
_DIFFERENTIABLE_ITERATIONS = 2


def rk4_step(field: Field, x: torch.Tensor, dt: float, substeps: int = 1) -> torch.Tensor:
    """Classical fourth-order Runge-Kutta over ``dt``, in ``substeps`` equal substeps.

    Args:
        field: dx/dt as a function of the state, (..., d) -> (..., d).
        x: (..., d) state at the start of the step.
        dt: step (s).
        substeps: number of RK4 substeps of dt / substeps.

    Returns:
        (..., d) state after ``dt``.
    """
    h = dt / substeps
    for _ in range(substeps):
        k1 = field(x)
        k2 = field(x + 0.5 * h * k1)
        k3 = field(x + 0.5 * h * k2)
        k4 = field(x + h * k3)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def default_tolerance(dtype: torch.dtype) -> float:
    """Fixed-point tolerance of ``midpoint_step`` in normalised units: 100 machine epsilons.

    That is ~2e-14 in float64 and ~1e-5 in float32, a few rounding errors of an O(1) state above
    what the iteration can reach, so it converges rather than stalls on rounding noise.
    """
    return 100.0 * torch.finfo(dtype).eps


def midpoint_step(
    field: Field,
    x: torch.Tensor,
    dt: float,
    *,
    scale: torch.Tensor,
    tol: float | None = None,
    max_iter: int = 50,
    substeps: int = 1,
) -> torch.Tensor:
    """Implicit midpoint x1 = x0 + dt f((x0 + x1) / 2), solved by fixed-point iteration.

    Implicit midpoint is symplectic and time-symmetric: for a Hamiltonian field its energy error
    stays bounded (O(dt^2), oscillating) instead of drifting, and quadratic invariants are kept
    exactly. The fixed-point iteration contracts when dt * Lip(f) / 2 < 1; for the non-stiff
    fields here (dt * Lip(f) ~ 0.1 at the record interval) it converges in a handful of iterations.

    The iteration runs without building a graph. Then two differentiable applications
    y <- x0 + dt f((x0 + y) / 2), started from the converged solution carrying an identity
    derivative in x0, give the forward value (two more contractions, so no less accurate) and the
    gradients: the state Jacobian matches the exact implicit one,
    (I - dt/2 f')^-1 (I + dt/2 f'), up to O((dt Lip f)^3), the order of the method's own local
    error, and parameter gradients to the same relative order. This avoids back-propagating
    through every iteration (each a double backward for the Hamiltonian models).

    Args:
        field: dx/dt as a function of the state, (..., d) -> (..., d).
        x: (..., d) state at the start of the step.
        dt: step (s).
        scale: (d,) state scale; convergence is judged on max |change / scale| so that small
            coordinates (momenta ~1e-2) converge as tightly as large ones.
        tol: fixed-point tolerance in normalised units, relative to max |x1 / scale| where that
            exceeds 1 (rounding grows with the state); ``None`` uses ``default_tolerance``.
        max_iter: iterations before giving up.
        substeps: number of midpoint substeps of dt / substeps.

    Returns:
        (..., d) state after ``dt``.

    Raises:
        RuntimeError: the iteration did not reach ``tol`` in ``max_iter`` iterations (dt too large
            for the field's stiffness: use more substeps).
    """
    tol = default_tolerance(x.dtype) if tol is None else tol
    h = dt / substeps
    for _ in range(substeps):
        x = _midpoint_substep(field, x, h, scale, tol, max_iter)
    return x


def _normalised_change(y_next: torch.Tensor, y: torch.Tensor, scale: torch.Tensor) -> tuple[float, float]:
    """(max |y_next - y| / scale, max |y_next| / scale) as Python floats (one device sync)."""
    if y.numel() == 0:
        return 0.0, 0.0
    pair = torch.stack([((y_next - y) / scale).abs().max(), (y_next / scale).abs().max()])
    change, size = pair.tolist()
    return change, size


def _midpoint_substep(
    field: Field, x: torch.Tensor, h: float, scale: torch.Tensor, tol: float, max_iter: int
) -> torch.Tensor:
    x0 = x.detach()
    with torch.no_grad():
        y = x0 + h * field(x0)  # explicit Euler predictor
        for _ in range(max_iter):
            y_next = x0 + h * field(0.5 * (x0 + y))
            change, size = _normalised_change(y_next, y, scale)
            y = y_next
            if change <= tol * max(1.0, size):  # relative once the state is larger than its scale
                break
        else:
            raise RuntimeError(f"implicit midpoint did not converge to {tol:.1e} in {max_iter} iterations (last "
                               f"change {change:.1e}); the step {h} s is too large for this field: use more substeps")
    y = y + (x - x0)  # same value, identity derivative in x
    for _ in range(_DIFFERENTIABLE_ITERATIONS):
        y = x + h * field(0.5 * (x + y))
    return y
