"""``structured``: H = 1/2 p^T Minv(q) p + V(q) with a Cholesky-factored Minv(q) and an MLP V(q)."""

from __future__ import annotations

import math
from typing import ClassVar

import torch
from torch.nn import functional

from pipeline.learners.checks import check_coordinates
from pipeline.learners.config import LearnerConfig
from pipeline.learners.hamiltonian import (
    HamiltonianLearner,
    QuadraticForm,
    constant_input,
    energy_heads,
    matvec,
    port_damping,
    port_field,
    port_heads,
    port_input,
)


def positive(x: torch.Tensor) -> torch.Tensor:
    """(x + sqrt(x^2 + 4)) / 2: positive, 1 at 0 (L(q) starts near I), ~x for large x and ~1/|x| far below 0.

    Not a softplus: its slope decays like 1/x^2 below zero, not like e^x, so a diagonal entry pushed
    far down early in training keeps a gradient that brings it back; the shifted softplus's slope at
    -13 is e^-12.5 (docs/learners.md, the energies' structure). In float32 the sum x + sqrt(x^2 + 4)
    loses digits as x falls, to a relative 1e-4 by -100: far below the raw entries that training reaches.
    """
    return 0.5 * (x + torch.sqrt(x * x + 4.0))


def positive_slope(x: torch.Tensor) -> torch.Tensor:
    """d positive / dx = positive(x) / sqrt(x^2 + 4)."""
    return positive(x) / torch.sqrt(x * x + 4.0)


_SOFTPLUS_INVERSE_OF_ONE = math.log(math.e - 1.0)  # softplus(0 + this) = 1: L(q) starts near I, as with positive


def shifted_softplus(x: torch.Tensor) -> torch.Tensor:
    """softplus(x + log(e - 1)): 1 at 0 like ``positive``, its slope vanishing like e^x below zero; the map of
    a structured checkpoint whose learner config names none (``checkpoint.upgrade_learner_config``)."""
    return functional.softplus(x + _SOFTPLUS_INVERSE_OF_ONE)


def shifted_softplus_slope(x: torch.Tensor) -> torch.Tensor:
    """d shifted_softplus / dx, as torch's softplus computes it (linear above its threshold of 20)."""
    shifted = x + _SOFTPLUS_INVERSE_OF_ONE
    return torch.where(shifted > 20, torch.ones_like(shifted), torch.sigmoid(shifted))


# LearnerConfig.cholesky_diagonal -> (the map, its slope)
DIAGONAL_MAPS = {"positive": (positive, positive_slope), "softplus": (shifted_softplus, shifted_softplus_slope)}


class Structured(HamiltonianLearner):
    """``structured``: mechanical structure H = 1/2 p^T Minv(q) p + V(q), dissipation D, input G.

    Minv(q) = energy_scale * P (L L^T + minv_eps I) P with P = diag(1 / p_scale) and L(q)
    lower-triangular with a positive diagonal (``positive``, or as recorded in ``cholesky_diagonal``), so
    Minv is positive definite by
    construction; V(q); D(q) = R R^T (+ d_eps I) and G(q) as in ``phnn``. L and V are heads of one
    trunk of q (``energy_heads``), R and G of another (``port_heads``). The physically parametrised
    variant is its own kind, ``physical``.
    """

    kind: ClassVar[str] = "structured"
    family: ClassVar[str] = "hamiltonian"
    default_lr: ClassVar[float] = 1e-2
    # From observed angles, the output error of whole windows grew the learned dissipation within the
    # first few steps at 1e-2, until its fastest decay left RK4's stable range at the record interval and
    # the rollouts blew up (docs/observations.md); a third of it trained.
    observed_lr: ClassVar[float] = 3e-3
    # V(q) started near a quadratic rather than a random surface (docs/training.md, training
    # methods); float64 helps it further at twice the time, so float64 stays an option.
    default_options: ClassVar[dict] = {"quadratic_init": True}
    options: ClassVar[frozenset[str]] = frozenset({"quadratic_init", "constant_g"})
    # A checkpoint written before the diagonal's map was recorded used the softplus, and keeps it.
    legacy_config: ClassVar[dict] = {"cholesky_diagonal": "softplus"}

    def __init__(self, config: LearnerConfig) -> None:
        super().__init__(config)
        n = config.n
        # A small gain on L's head: L starts near the identity (see _factor_from_raw), so Minv starts
        # isotropic in scaled units instead of with random eigenvalues up to ~n that make it stiff.
        # L's head has the lower triangle's n (n + 1) / 2 entries, spread onto the n x n matrix.
        rows, cols = torch.tril_indices(n, n)
        spread = torch.zeros(n * n, len(rows))
        spread[rows * n + cols, torch.arange(len(rows))] = 1.0
        self.energy_net = energy_heads(config, {"mass": (len(rows), 0.1)}, spread={"mass": spread})
        self.port_net = port_heads(config)
        self.potential_quadratic = QuadraticForm(n) if config.quadratic_init else None
        self.input_constant = constant_input(config) if config.constant_g else None
        self.register_buffer("identity", torch.eye(n), persistent=False)
        self._diagonal_map, self._diagonal_slope = DIAGONAL_MAPS[config.cholesky_diagonal]

    def _cholesky_factor(self, q: torch.Tensor) -> torch.Tensor:
        """L(q), (..., n, n), lower-triangular with positive diagonal (scaled units)."""
        return self._factor_from_raw(self.energy_net(self.scaled_q(q), ("mass",))[0]["mass"])

    def _factor_from_raw(self, raw: torch.Tensor) -> torch.Tensor:
        """L from the mass head's (..., n * n) output: zero above the diagonal (the spread), ``positive`` on it."""
        return self._factor_and_diagonal(raw.unflatten(-1, (self.n, self.n)))[0]

    def _factor_and_diagonal(self, raw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(L, the raw diagonal) from the (..., n, n) raw entries: ``positive`` acts on the n diagonal
        entries alone, which are put back by adding the change on the diagonal (no n x n select)."""
        diagonal = raw.diagonal(dim1=-2, dim2=-1)
        change = self._diagonal_map(diagonal) - diagonal
        return raw + self.identity * change.unsqueeze(-1), diagonal

    def _potential(self, z: torch.Tensor, heads: dict[str, torch.Tensor]) -> torch.Tensor:
        """V / energy_scale (...,) from the trunk's ``potential`` head (and the quadratic form) at z."""
        value = heads["potential"].squeeze(-1)
        if self.potential_quadratic is not None:
            value = value + self.potential_quadratic.value_and_gradient(z)[0]
        return value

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
        z = self.scaled_q(q)
        heads, _ = self.energy_net(z)
        p_scaled = p / self.p_scale  # no offset: kinetic energy must vanish at p = 0
        lt_p = matvec(self._factor_from_raw(heads["mass"]).transpose(-1, -2), p_scaled)
        kinetic = 0.5 * ((lt_p**2).sum(-1) + self.config.minv_eps * (p_scaled**2).sum(-1))
        return self.energy_scale() * (kinetic + self._potential(z, heads))

    def _energy_gradient(self, q: torch.Tensor, p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """dH/dq and dH/dp of ``_energy`` written out (the port-Hamiltonian test checks it against autograd),
        from one evaluation of the energy's trunk.

        With s = p / p_scale, w = L^T s and z = (q - q_offset) / q_scale: H = E (|w|^2 / 2 + eps |s|^2 / 2
        + V(z)), so dH/dp = E (L w + eps s) / p_scale and dH/dL_ij = E s_i w_j, carried back through the
        positive diagonal and L's head (whose spread drops the entries above the diagonal), plus
        E dV/dz, over q_scale.
        """
        z = self.scaled_q(q)
        s = p / self.p_scale
        heads, tape = self.energy_net(z)
        factor, diagonal = self._factor_and_diagonal(heads["mass"].unflatten(-1, (self.n, self.n)))
        w = (factor * s.unsqueeze(-1)).sum(-2)  # L^T s
        energy = self.energy_scale()
        dh_dp = energy * (matvec(factor, w) + self.config.minv_eps * s) / self.p_scale
        slope = self._diagonal_slope(diagonal)
        # s_i w_j, its diagonal times positive' (added as the change, as in _factor_and_diagonal)
        d_raw = s.unsqueeze(-1) * w.unsqueeze(-2) + self.identity * (s * w * (slope - 1)).unsqueeze(-1)
        d_z = self.energy_net.vjp(tape, {"mass": d_raw.flatten(-2),
                                         "potential": torch.ones_like(heads["potential"])})
        if self.potential_quadratic is not None:
            d_z = d_z + self.potential_quadratic.value_and_gradient(z)[1]
        return energy * d_z / self.q_scale, dh_dp

    def _gradient_and_heads(self, q: torch.Tensor,
                            p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
        """(dH/dq, dH/dp) and the ports' heads (``port_field``)."""
        return *self._energy_gradient(q, p), self.port_net(self.scaled_q(q))[0]

    def _field(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return port_field(self, x, u)

    def _damping(self, q: torch.Tensor) -> torch.Tensor:
        return port_damping(self, self.port_net(self.scaled_q(q), ("dissipation",))[0])

    def _input(self, q: torch.Tensor) -> torch.Tensor:
        heads = {} if self.input_constant is not None else self.port_net(self.scaled_q(q), ("input",))[0]
        return port_input(self, heads, self.input_constant, q.shape[:-1])
