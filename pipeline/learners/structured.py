"""``structured``: H = 1/2 p^T Minv(q) p + V(q) with a Cholesky-factored Minv(q) and an MLP V(q)."""

from __future__ import annotations

import math
from typing import ClassVar

import torch
from torch.nn import functional

from pipeline.learners.checks import check_coordinates
from pipeline.learners.config import LearnerConfig
from pipeline.learners.hamiltonian import (
    DissipationNet,
    HamiltonianLearner,
    InputMatrix,
    QuadraticForm,
    energy_mlp,
    matvec,
    mlp_energy,
)
from pipeline.learners.mlp import mlp, mlp_forward, mlp_vjp

_SOFTPLUS_INVERSE_OF_ONE = math.log(math.e - 1.0)  # softplus(0 + this) = 1: L(q) starts near I


class Structured(HamiltonianLearner):
    """``structured``: mechanical structure H = 1/2 p^T Minv(q) p + V(q), dissipation D, input G.

    Minv(q) = energy_scale * P (L L^T + minv_eps I) P with P = diag(1 / p_scale) and L(q)
    lower-triangular from an MLP with a softplus (positive) diagonal, so Minv is positive definite
    by construction; V(q) an MLP; D(q) = R R^T (+ d_eps I) and G(q) as in ``phnn``. The
    physically parametrised variant is its own kind, ``physical``.
    """

    kind: ClassVar[str] = "structured"
    family: ClassVar[str] = "hamiltonian"
    default_lr: ClassVar[float] = 1e-2
    # V(q) started near a quadratic rather than a random surface (docs/learners.md, training
    # methods); float64 helps it further at twice the time, so float64 stays an option.
    default_options: ClassVar[dict] = {"quadratic_init": True}

    def __init__(self, config: LearnerConfig) -> None:
        super().__init__(config)
        n = config.n
        self.input_net = InputMatrix(config)
        # Small output layer: L starts near the identity (see _cholesky_factor), so Minv starts
        # isotropic in scaled units instead of with random eigenvalues up to ~n that make it stiff.
        self.mass_net = mlp(n, n * (n + 1) // 2, config.hidden, config.activation, out_gain=0.1)
        self.potential_net = energy_mlp(n, config)
        self.potential_quadratic = QuadraticForm(n) if config.quadratic_init else None
        self.dissipation_net = DissipationNet(config)
        rows, cols = torch.tril_indices(n, n)
        self.register_buffer("tril_rows", rows, persistent=False)
        self.register_buffer("tril_cols", cols, persistent=False)

    def _cholesky_factor(self, q: torch.Tensor) -> torch.Tensor:
        """L(q), (..., n, n), lower-triangular with positive diagonal (scaled units)."""
        return self._factor_from_raw(self.mass_net(self.scaled_q(q)))

    def _factor_from_raw(self, raw: torch.Tensor) -> torch.Tensor:
        diagonal = self.tril_rows == self.tril_cols
        values = torch.where(diagonal, functional.softplus(raw + _SOFTPLUS_INVERSE_OF_ONE), raw)
        factor = raw.new_zeros(*raw.shape[:-1], self.n, self.n)
        factor[..., self.tril_rows, self.tril_cols] = values
        return factor

    def inverse_mass_matrix(self, q: torch.Tensor) -> torch.Tensor:
        """Minv(q) (1 / (kg m^2)), (..., n, n), positive definite.

        Args:
            q: (..., n) joint angles (rad).
        """
        q = check_coordinates(q, self.n, self.q_scale)
        factor = self._cholesky_factor(q)
        eye = torch.eye(self.n, dtype=q.dtype, device=q.device)
        inner = factor @ factor.transpose(-1, -2) + self.config.minv_eps * eye
        inv_p = 1.0 / self.p_scale
        return self.energy_scale() * inner * (inv_p.unsqueeze(-1) * inv_p)

    def _energy(self, q: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        p_scaled = p / self.p_scale  # no offset: kinetic energy must vanish at p = 0
        lt_p = matvec(self._cholesky_factor(q).transpose(-1, -2), p_scaled)
        kinetic = 0.5 * ((lt_p**2).sum(-1) + self.config.minv_eps * (p_scaled**2).sum(-1))
        potential, _ = mlp_energy(self.potential_net, self.potential_quadratic, self.scaled_q(q))
        return self.energy_scale() * (kinetic + potential)

    def _energy_gradient(self, q: torch.Tensor, p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """dH/dq and dH/dp of ``_energy`` written out (the port-Hamiltonian test checks it against autograd).

        With s = p / p_scale, w = L^T s and z = (q - q_offset) / q_scale: H = E (|w|^2 / 2 + eps |s|^2 / 2
        + V(z)), so dH/dp = E (L w + eps s) / p_scale and dH/dL_ij = E s_i w_j on the lower triangle,
        carried back through the softplus diagonal and the mass network, plus E dV/dz, over q_scale.
        """
        z = self.scaled_q(q)
        s = p / self.p_scale
        raw, mass_tape = mlp_forward(self.mass_net, z)
        factor = self._factor_from_raw(raw)
        w = matvec(factor.transpose(-1, -2), s)
        energy = self.energy_scale()
        dh_dp = energy * (matvec(factor, w) + self.config.minv_eps * s) / self.p_scale
        shifted = raw + _SOFTPLUS_INVERSE_OF_ONE
        slope = torch.where(shifted > 20, torch.ones_like(raw), torch.sigmoid(shifted))  # softplus', as torch's
        diagonal = self.tril_rows == self.tril_cols
        d_raw = s[..., self.tril_rows] * w[..., self.tril_cols] * torch.where(diagonal, slope, torch.ones_like(raw))
        _, d_potential = mlp_energy(self.potential_net, self.potential_quadratic, z)
        d_z = mlp_vjp(self.mass_net, mass_tape, d_raw) + d_potential
        return energy * d_z / self.q_scale, dh_dp

    def _damping(self, q: torch.Tensor) -> torch.Tensor:
        return self._physical_damping(self.dissipation_net(self.scaled_q(q)))

    def _input(self, q: torch.Tensor) -> torch.Tensor:
        return self._physical_input(self.input_net(self.scaled_q(q)))
