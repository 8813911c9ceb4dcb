"""``structured``: H = 1/2 p^T Minv(q) p + V(q) with learned or physically parametrised terms."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import ClassVar

import torch
from torch import nn
from torch.nn import functional

from pipeline.learners.checks import check_coordinates
from pipeline.learners.config import LearnerConfig
from pipeline.learners.hamiltonian import DissipationNet, HamiltonianLearner, InputMatrix, matvec
from pipeline.learners.mlp import mlp
from pipeline.learners.physical import coupled_matrix, incidence_matrix, reduce, reference_values

_LOG_NAMES = ("J", "K", "B", "k", "b")
_SOFTPLUS_INVERSE_OF_ONE = math.log(math.e - 1.0)  # softplus(0 + this) = 1: L(q) starts near I


def _quadratic(matrix: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """v^T X v for (..., n) v and (n, n) or (..., n, n) X -> (...,)."""
    return (v * matvec(matrix, v)).sum(-1)


class Structured(HamiltonianLearner):
    """``structured``: mechanical structure H = 1/2 p^T Minv(q) p + V(q), dissipation D, input G.

    Neural (``physical=False``): Minv(q) = energy_scale * P (L L^T + minv_eps I) P with
    P = diag(1 / p_scale) and L(q) lower-triangular from an MLP with a softplus (positive) diagonal,
    so Minv is positive definite by construction; V(q) an MLP; D(q) = R R^T (+ d_eps I) and G(q)
    as in ``phnn``.

    Physical (``physical=True``, paper section III-B): M = diag(J) constant, V = 1/2 q^T K q
    (rest at q = 0, as MJCF springs with springref 0), K = diag(K_i) + sum k_ij d d^T and
    D = diag(B_i) + sum b_ij d d^T with d = e_j - e_i over ``couplings``, reduced by the constraint
    matrix A to A^T M A, A^T K A, A^T D A; G(q) an MLP or a constant. J, K, B, k, b are positive
    through a log parametrisation relative to ``physical.reference_values`` of the scales.
    """

    kind: ClassVar[str] = "structured"

    def __init__(self, config: LearnerConfig) -> None:
        super().__init__(config)
        self.physical = config.physical
        self.input_net = InputMatrix(config)
        if self.physical:
            self._init_physical(config)
        else:
            self._init_neural(config)

    def _init_neural(self, config: LearnerConfig) -> None:
        n = config.n
        # Small output layer: L starts near the identity (see _cholesky_factor), so Minv starts
        # isotropic in scaled units instead of with random eigenvalues up to ~n that make it stiff.
        self.mass_net = mlp(n, n * (n + 1) // 2, config.hidden, config.activation, out_gain=0.1)
        self.potential_net = mlp(n, 1, config.hidden, config.activation)
        self.dissipation_net = DissipationNet(config)
        rows, cols = torch.tril_indices(n, n)
        self.register_buffer("tril_rows", rows, persistent=False)
        self.register_buffer("tril_cols", cols, persistent=False)

    def _constants(self) -> dict[str, torch.Tensor]:
        constants = super()._constants()
        config = self.config
        if config.physical:  # the constraint matrix A and the couplings' incidence matrix
            a = config.constraint_matrix
            eye = torch.eye(config.n, dtype=torch.float64)
            constants["constraint"] = eye if a is None else torch.tensor(a, dtype=torch.float64)
            constants["incidence"] = incidence_matrix(config.couplings, config.n_full)
        return constants

    def _init_physical(self, config: LearnerConfig) -> None:
        # Guesses are applied here, relative to the scales in torch's default dtype; a float64 build
        # then holds them to float32 precision, which is plenty for a starting point.
        n_full, n_couplings = config.n_full, len(config.couplings)
        for name, size in zip(_LOG_NAMES, (n_full, n_full, n_full, n_couplings, n_couplings), strict=True):
            self.register_parameter(f"log_{name}", nn.Parameter(torch.zeros(size)))
        if config.physical_init:
            self.set_physical_parameters(**dict(config.physical_init))

    # Neural terms.

    def _cholesky_factor(self, q: torch.Tensor) -> torch.Tensor:
        """L(q), (..., n, n), lower-triangular with positive diagonal (scaled units); neural only."""
        raw = self.mass_net(self.scaled_q(q))
        diagonal = self.tril_rows == self.tril_cols
        values = torch.where(diagonal, functional.softplus(raw + _SOFTPLUS_INVERSE_OF_ONE), raw)
        factor = raw.new_zeros(*raw.shape[:-1], self.n, self.n)
        factor[..., self.tril_rows, self.tril_cols] = values
        return factor

    def inverse_mass_matrix(self, q: torch.Tensor) -> torch.Tensor:
        """Minv(q) (1 / (kg m^2)), (..., n, n), positive definite.

        Args:
            q: (..., n) joint angles (rad); the physical model's Minv does not depend on them.
        """
        q = check_coordinates(q, self.n, self.q_scale)
        if self.physical:
            minv = torch.linalg.inv(self.reduced_matrices()["M"])
            return minv.expand(*q.shape[:-1], self.n, self.n)
        factor = self._cholesky_factor(q)
        eye = torch.eye(self.n, dtype=q.dtype, device=q.device)
        inner = factor @ factor.transpose(-1, -2) + self.config.minv_eps * eye
        inv_p = 1.0 / self.p_scale
        return self.energy_scale() * inner * (inv_p.unsqueeze(-1) * inv_p)

    # Hamiltonian pieces.

    def _energy(self, q: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        if self.physical:
            matrices = self.reduced_matrices()
            return 0.5 * _quadratic(torch.linalg.inv(matrices["M"]), p) + 0.5 * _quadratic(matrices["K"], q)
        p_scaled = p / self.p_scale  # no offset: kinetic energy must vanish at p = 0
        lt_p = matvec(self._cholesky_factor(q).transpose(-1, -2), p_scaled)
        kinetic = 0.5 * ((lt_p**2).sum(-1) + self.config.minv_eps * (p_scaled**2).sum(-1))
        potential = self.potential_net(self.scaled_q(q)).squeeze(-1)
        return self.energy_scale() * (kinetic + potential)

    def _damping(self, q: torch.Tensor) -> torch.Tensor:
        if self.physical:
            return self.reduced_matrices()["D"].expand(*q.shape[:-1], self.n, self.n)
        return self._physical_damping(self.dissipation_net(self.scaled_q(q)))

    def _input(self, q: torch.Tensor) -> torch.Tensor:
        return self._physical_input(self.input_net(self.scaled_q(q)))

    # The physical model's field in closed form, its constant matrices computed once per step.

    def _field(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        if not self.physical:
            return super()._field(x, u)
        return self._physical_field(self._physical_terms(), x, u)

    def _field_at(self, u: torch.Tensor) -> Callable[[torch.Tensor], torch.Tensor]:
        if not self.physical:
            return super()._field_at(u)
        terms = self._physical_terms()  # parameters are fixed over a step: build the matrices once
        return lambda x: self._physical_field(terms, x, u)

    def _physical_terms(self) -> dict[str, torch.Tensor]:
        matrices = self.reduced_matrices()
        terms = {"Minv": torch.linalg.inv(matrices["M"]), "K": matrices["K"], "D": matrices["D"]}
        if self.config.constant_g:
            terms["G"] = self._physical_input(self.input_net.constant)
        return terms

    def _physical_field(self, terms: dict[str, torch.Tensor], x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """H = 1/2 p^T M^-1 p + 1/2 q^T K q with constant M, K, so q' = dH/dp = M^-1 p and
        p' = -dH/dq - D q' + G u = -K q - D q' + G u: autograd of ``_energy`` gives the same (tested)."""
        q, p = x[..., : self.n], x[..., self.n :]
        qdot = matvec(terms["Minv"], p)
        gain = terms["G"] if "G" in terms else self._input(q)
        pdot = matvec(gain, u) - matvec(terms["K"], q) - matvec(terms["D"], qdot)
        return torch.cat([qdot, pdot], dim=-1)

    # Physical parameters.

    def _require_physical(self) -> None:
        if not self.physical:
            raise ValueError("expected a structured model built with physical=True, got physical=False")

    def physical_parameters(self) -> dict[str, torch.Tensor]:
        """Identified parameters in physical units (differentiable; ``.detach()`` to report).

        Returns:
            ``J`` (n_full,) kg m^2, ``K`` (n_full,) N m/rad, ``B`` (n_full,) N m s/rad per full joint;
            ``k`` (n_couplings,) N m/rad, ``b`` (n_couplings,) N m s/rad per coupling, in
            ``config.couplings`` order; with ``constant_g`` also ``G`` (n, m).
        """
        self._require_physical()
        refs = reference_values(self.q_scale, self.p_scale, self.t_scale)
        out = {name: refs[name] * torch.exp(getattr(self, f"log_{name}")) for name in _LOG_NAMES}
        if self.config.constant_g:
            out["G"] = self._physical_input(self.input_net.constant)
        return out

    @torch.no_grad()
    def set_physical_parameters(self, **values: float | Sequence[float] | torch.Tensor) -> None:
        """Sets parameters from physical units; names as ``physical_parameters``, one value broadcasts.

        Raises:
            ValueError: unknown name, wrong size, non-positive J/K/B/k/b, or G without ``constant_g``.
        """
        self._require_physical()
        refs = reference_values(self.q_scale, self.p_scale, self.t_scale)
        for name, value in values.items():
            if name == "G":
                self._set_constant_g(value)
                continue
            if name not in _LOG_NAMES:
                raise ValueError(f"expected physical parameter names among {(*_LOG_NAMES, 'G')}, got {name!r}")
            target = getattr(self, f"log_{name}")
            tensor = torch.as_tensor(value, dtype=target.dtype, device=target.device).reshape(-1)
            if tensor.numel() not in (1, target.numel()):
                raise ValueError(f"expected {target.numel()} values (or one) for {name}, got {tensor.numel()}")
            if not bool((tensor > 0).all()) or not bool(torch.isfinite(tensor).all()):
                raise ValueError(f"expected positive finite {name}, got {tensor.tolist()}")
            target.copy_(torch.log(tensor / refs[name]).expand_as(target))

    def _set_constant_g(self, value: float | Sequence[float] | torch.Tensor) -> None:
        if not self.config.constant_g:
            raise ValueError("expected constant_g=True to set G (with constant_g=False G(q) is an MLP)")
        target = self.input_net.constant
        tensor = torch.as_tensor(value, dtype=target.dtype, device=target.device).reshape(-1)
        if tensor.numel() != self.n * self.m:
            raise ValueError(f"expected {self.n * self.m} values (n x m, row-major) for G, got {tensor.numel()}")
        gain = tensor.reshape(self.n, self.m)
        target.copy_(gain * self.u_scale / (self.p_scale / self.t_scale).unsqueeze(-1))

    def full_matrices(self) -> dict[str, torch.Tensor]:
        """M = diag(J), K and D of the full joints, each (n_full, n_full), physical units."""
        values = self.physical_parameters()
        return {
            "M": torch.diag(values["J"]),
            "K": coupled_matrix(values["K"], values["k"], self.incidence),
            "D": coupled_matrix(values["B"], values["b"], self.incidence),
        }

    def reduced_matrices(self) -> dict[str, torch.Tensor]:
        """A^T M A, A^T K A, A^T D A, each (n, n), physical units (physical model only)."""
        return {name: reduce(matrix, self.constraint) for name, matrix in self.full_matrices().items()}
