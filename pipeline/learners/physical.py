"""``physical``: the physically parametrised port-Hamiltonian model (paper section III-B).

Per full joint i: inertia J_i, stiffness K_i, damping B_i; per coupled pair (i, j): a spring k_ij
and damper b_ij acting on q_j - q_i, as MuJoCo's fixed tendons L = q_j - q_i do. With a constant
constraint q_full = A q the reduced matrices are A^T X A, so identified values stay per joint and
compare directly with the MJCF's.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import ClassVar

import torch
from torch import nn

from pipeline.learners.checks import check_coordinates
from pipeline.learners.config import PASSIVE, LearnerConfig
from pipeline.learners.hamiltonian import HamiltonianLearner, InputMatrix, matvec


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
    return dict(zip(PASSIVE, (r * t_scale, r / t_scale, r, r / t_scale, r), strict=True))


def _quadratic(matrix: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """v^T X v for (..., n) v and (n, n) or (..., n, n) X -> (...,)."""
    return (v * matvec(matrix, v)).sum(-1)


class Physical(HamiltonianLearner):
    """``physical``: M = diag(J) constant, V = 1/2 q^T K q, D constant, G(q) an MLP or a constant.

    V rests at q = 0, as MJCF springs with springref 0; K = diag(K_i) + sum k_ij d d^T and
    D = diag(B_i) + sum b_ij d d^T with d = e_j - e_i over ``config.couplings``, reduced by the
    constraint matrix A to A^T M A, A^T K A, A^T D A. J, K, B, k, b are positive through a log
    parametrisation relative to ``reference_values`` of the scales. It is handed the mechanism's
    topology (which joints are coupled, the constraint matrix), never its parameter values.
    """

    kind: ClassVar[str] = "physical"
    family: ClassVar[str] = "physical"
    topology: ClassVar[bool] = True
    identifies: ClassVar[bool] = True
    # Its few log-parameters (J, K, B, k, b) must travel decades from a random start.
    default_lr: ClassVar[float] = 3e-2
    # From observed angles its start is the weak form's and J..b are held: what trains is G(q) and f, whose
    # MLP at 3e-2 was thrown about whenever the curriculum doubled the windows; a tenth of it halved the
    # plant's 5 s test error (docs/observations.md).
    observed_lr: ClassVar[float] = 3e-3
    # The passive mechanics fitted by least squares to the free responses and held there while G(q)
    # and the force train: trained end to end from 1 instead, the springs trade off against G(q)
    # (docs/training.md, training methods). "auto": the least-squares start where the training
    # split has free responses enough to fit it, else the random one.
    default_options: ClassVar[dict] = {"init": "auto", "constant_force": True, "hold": PASSIVE}
    options: ClassVar[frozenset[str]] = frozenset({"constant_g", "init", "constant_force", "hold"})

    def __init__(self, config: LearnerConfig) -> None:
        super().__init__(config)
        self.input_net = InputMatrix(config)
        # Guesses are applied here, relative to the scales in torch's default dtype; a float64 build
        # then holds them to float32 precision, which is plenty for a starting point.
        n_full, n_couplings = config.n_full, len(config.couplings)
        for name, size in zip(PASSIVE, (n_full, n_full, n_full, n_couplings, n_couplings), strict=True):
            self.register_parameter(f"log_{name}", nn.Parameter(torch.zeros(size)))
        # A constant generalised force in units of p_scale / t_scale, as G's output (starts at 0).
        self.force = nn.Parameter(torch.zeros(config.n)) if config.constant_force else None
        if config.physical_init:
            self.set_physical_parameters(**dict(config.physical_init))

    def _constants(self) -> dict[str, torch.Tensor]:
        constants = super()._constants()
        config = self.config  # the constraint matrix A and the couplings' incidence matrix
        a = config.constraint_matrix
        eye = torch.eye(config.n, dtype=torch.float64)
        constants["constraint"] = eye if a is None else torch.tensor(a, dtype=torch.float64)
        constants["incidence"] = incidence_matrix(config.couplings, config.n_full)
        return constants

    def inverse_mass_matrix(self, q: torch.Tensor) -> torch.Tensor:
        """(A^T M A)^-1 (1 / (kg m^2)), (..., n, n), the same at every q.

        Args:
            q: (..., n) joint angles (rad), for the batch shape only.
        """
        q = check_coordinates(q, self.n, self.q_scale)
        minv = torch.linalg.inv(self.reduced_matrices()["M"])
        return minv.expand(*q.shape[:-1], self.n, self.n)

    def _energy(self, q: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        matrices = self.reduced_matrices()
        energy = 0.5 * _quadratic(torch.linalg.inv(matrices["M"]), p) + 0.5 * _quadratic(matrices["K"], q)
        if self.force is not None:
            energy = energy - (self._physical_force() * q).sum(-1)
        return energy

    def _physical_force(self) -> torch.Tensor:
        return self.force * self.p_scale / self.t_scale

    def _damping(self, q: torch.Tensor) -> torch.Tensor:
        return self.reduced_matrices()["D"].expand(*q.shape[:-1], self.n, self.n)

    def _input(self, q: torch.Tensor) -> torch.Tensor:
        return self._physical_input(self.input_net(self.scaled_q(q)))

    # The physical model's field in closed form, its constant matrices computed once per step.

    def _field(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return self._physical_field(self._physical_terms(), x, u)

    def _field_at(self, u: torch.Tensor) -> Callable[[torch.Tensor], torch.Tensor]:
        terms = self._physical_terms()  # parameters are fixed over a step: build the matrices once
        return lambda x: self._physical_field(terms, x, u)

    def _physical_terms(self) -> dict[str, torch.Tensor]:
        matrices = self.reduced_matrices()
        terms = {"Minv": torch.linalg.inv(matrices["M"]), "K": matrices["K"], "D": matrices["D"]}
        if self.config.constant_g:
            terms["G"] = self._physical_input(self.input_net.constant)
        if self.force is not None:
            terms["f"] = self._physical_force()
        return terms

    def _physical_field(self, terms: dict[str, torch.Tensor], x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """H = 1/2 p^T M^-1 p + 1/2 q^T K q (- f^T q) with constant M, K, so q' = dH/dp = M^-1 p and
        p' = -dH/dq - D q' + G u = -K q (+ f) - D q' + G u: autograd of ``_energy`` gives the same (tested)."""
        q, p = x[..., : self.n], x[..., self.n :]
        qdot = matvec(terms["Minv"], p)
        gain = terms["G"] if "G" in terms else self._input(q)
        pdot = matvec(gain, u) - matvec(terms["K"], q) - matvec(terms["D"], qdot)
        if "f" in terms:
            pdot = pdot + terms["f"]
        return torch.cat([qdot, pdot], dim=-1)

    # Physical parameters.

    def physical_parameters(self) -> dict[str, torch.Tensor]:
        """Identified parameters in physical units (differentiable; ``.detach()`` to report).

        Returns:
            ``J`` (n_full,) kg m^2, ``K`` (n_full,) N m/rad, ``B`` (n_full,) N m s/rad per full joint;
            ``k`` (n_couplings,) N m/rad, ``b`` (n_couplings,) N m s/rad per coupling, in
            ``config.couplings`` order; with ``constant_g`` also ``G`` (n, m); with ``constant_force``
            also ``f`` (n,) N m.
        """
        refs = reference_values(self.q_scale, self.p_scale, self.t_scale)
        out = {name: refs[name] * torch.exp(getattr(self, f"log_{name}")) for name in PASSIVE}
        if self.config.constant_g:
            out["G"] = self._physical_input(self.input_net.constant)
        if self.force is not None:
            out["f"] = self._physical_force()
        return out

    @torch.no_grad()
    def set_physical_parameters(self, **values: float | Sequence[float] | torch.Tensor) -> None:
        """Sets parameters from physical units; names as ``physical_parameters``, one value broadcasts.

        Raises:
            ValueError: unknown name, wrong size, non-positive J/K/B/k/b, G without ``constant_g`` or f
                without ``constant_force``.
        """
        refs = reference_values(self.q_scale, self.p_scale, self.t_scale)
        for name, value in values.items():
            if name == "G":
                self._set_constant_g(value)
                continue
            if name == "f":
                self._set_force(value)
                continue
            if name not in PASSIVE:
                raise ValueError(f"expected physical parameter names among {(*PASSIVE, 'G', 'f')}, got {name!r}")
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

    def hold_parameters(self, names: Sequence[str]) -> None:
        """Holds J, K, B, k or b at their current values: the optimiser never sees them.

        Raises:
            ValueError: a name outside J, K, B, k, b.
        """
        unknown = [n for n in names if n not in PASSIVE]
        if unknown:
            raise ValueError(f"expected held parameters among {PASSIVE}, got {unknown}")
        for name in names:
            getattr(self, f"log_{name}").requires_grad_(False)

    def _set_force(self, value: float | Sequence[float] | torch.Tensor) -> None:
        if self.force is None:
            raise ValueError("expected constant_force=True to set f")
        tensor = torch.as_tensor(value, dtype=self.force.dtype, device=self.force.device).reshape(-1)
        if tensor.numel() not in (1, self.n) or not bool(torch.isfinite(tensor).all()):
            raise ValueError(f"expected {self.n} finite values (or one) for f, got {tensor.tolist()}")
        self.force.copy_((tensor / (self.p_scale / self.t_scale)).expand_as(self.force))

    def full_matrices(self) -> dict[str, torch.Tensor]:
        """M = diag(J), K and D of the full joints, each (n_full, n_full), physical units."""
        values = self.physical_parameters()
        inertia, stiffness, damping, coupling_stiffness, coupling_damping = PASSIVE
        return {
            "M": torch.diag(values[inertia]),
            "K": coupled_matrix(values[stiffness], values[coupling_stiffness], self.incidence),
            "D": coupled_matrix(values[damping], values[coupling_damping], self.incidence),
        }

    def reduced_matrices(self) -> dict[str, torch.Tensor]:
        """A^T M A, A^T K A, A^T D A, each (n, n), physical units."""
        return {name: reduce(matrix, self.constraint) for name, matrix in self.full_matrices().items()}
