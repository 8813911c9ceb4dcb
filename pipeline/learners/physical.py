"""Pure functions for the physically parametrised structured model (paper section III-B).

Per full joint i: inertia J_i, stiffness K_i, damping B_i; per coupled pair (i, j): a spring k_ij
and damper b_ij acting on q_j - q_i, as MuJoCo's fixed tendons L = q_j - q_i do. With a constant
constraint q_full = A q the reduced matrices are A^T X A, so identified values stay per joint and
compare directly with the MJCF's.
"""

from __future__ import annotations

import torch


def incidence_matrix(couplings: tuple[tuple[int, int], ...], n_full: int) -> torch.Tensor:
    """(n_couplings, n_full) float64 rows e_j - e_i: row c of C q_full is coupling c's stretch q_j - q_i."""
    c = torch.zeros(len(couplings), n_full, dtype=torch.float64)
    for row, (i, j) in enumerate(couplings):
        c[row, i], c[row, j] = -1.0, 1.0
    return c


def coupled_matrix(diagonal: torch.Tensor, weights: torch.Tensor, incidence: torch.Tensor) -> torch.Tensor:
    """diag(diagonal) + sum_c weights_c (e_j - e_i)(e_j - e_i)^T = diag(diagonal) + C^T diag(weights) C.

    Args:
        diagonal: (n_full,) per-joint values.
        weights: (n_couplings,) per-coupling values.
        incidence: (n_couplings, n_full) from ``incidence_matrix``.

    Returns:
        (n_full, n_full) symmetric; positive definite when all values are positive.
    """
    return torch.diag(diagonal) + incidence.T @ (weights.unsqueeze(-1) * incidence)


def reduce(matrix: torch.Tensor, constraint: torch.Tensor) -> torch.Tensor:
    """A^T X A: a full-joint quadratic form in the n independent coordinates, (n, n)."""
    return constraint.T @ matrix @ constraint


def reference_values(q_scale: torch.Tensor, p_scale: torch.Tensor, t_scale: torch.Tensor) -> dict[str, torch.Tensor]:
    """Unit of each physical parameter in the scaled coordinates (a scalar each).

    With r = p_scale / q_scale (geometric mean over coordinates; N m s/rad): J ~ r t_scale,
    B ~ r, K ~ r / t_scale, since p = J q', p' ~ B q' and p' ~ K q. Parameters are stored as
    log(value / reference), so "1 after scaling" is the default start.
    """
    r = torch.exp(torch.log(p_scale / q_scale).mean())
    return {"J": r * t_scale, "K": r / t_scale, "B": r, "k": r / t_scale, "b": r}
