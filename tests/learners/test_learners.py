"""The learners keep the structure they claim, in physical units, and share one checked interface."""

from __future__ import annotations

import dataclasses
import io
import json

import numpy as np
import pytest
import torch

from pipeline.learners import (
    LEARNERS,
    LearnerConfig,
    Scales,
    build,
    derivative_loss,
    fit_scales,
    next_state_loss,
    rollout,
    rollout_loss,
)

F64 = torch.float64
# Scales far from 1, like the finger's (momenta ~1e-2 N m s, tensions ~100 N), with offsets, so
# that any missing or misplaced scale factor shows up.
SCALES = Scales(
    q_scale=(0.5, 1.2),
    p_scale=(0.01, 0.02),
    u_scale=(50.0, 80.0, 100.0),
    t_scale=0.3,
    q_offset=(0.1, -0.2),
    p_offset=(0.0, 0.001),
    u_offset=(20.0, 30.0, 40.0),
)
SMALL = {"n": 2, "m": 3, "hidden": (8, 8), "scales": SCALES}
# Three full joints, the third following the second (q3 = 0.7 q2) like the finger's DIP.
CONSTRAINT = ((1.0, 0.0), (0.0, 1.0), (0.0, 0.7))
PHYSICAL = {**SMALL, "couplings": ((0, 1), (1, 2)), "constraint_matrix": CONSTRAINT}
# (kind, config) of every model family, the physical structured model included.
VARIANTS = {
    "nn": ("nn", SMALL),
    "node": ("node", SMALL),
    "accel": ("accel", SMALL),
    "hnn": ("hnn", SMALL),
    "phnn": ("phnn", SMALL),
    "structured": ("structured", SMALL),
    "physical": ("physical", PHYSICAL),
    "physical_constant_g": ("physical", {**PHYSICAL, "constant_g": True}),
    # a nonzero constant force (as gravity), so that its energy term -f^T q is checked too
    "physical_force": ("physical", {**PHYSICAL, "constant_force": True, "physical_init": {"f": (0.3, -0.2)}}),
    "hnn_quadratic": ("hnn", {**SMALL, "quadratic_init": True}),
    "phnn_separable": ("phnn", {**SMALL, "separable": True, "quadratic_init": True}),
    "structured_quadratic": ("structured", {**SMALL, "quadratic_init": True, "constant_g": True}),
    "structured_softplus": ("structured", {**SMALL, "cholesky_diagonal": "softplus"}),
}
FIELD_VARIANTS = [name for name in VARIANTS if name != "nn"]
PORT_VARIANTS = ["phnn", "structured", "physical", "physical_constant_g", "physical_force"]


def make(name: str, seed: int = 0, dtype: torch.dtype = F64, **overrides):
    kind, options = VARIANTS[name]
    torch.manual_seed(seed)
    return build(kind, LearnerConfig(**{**options, **overrides}), dtype=dtype)


def sample(model, batch: int = 5, seed: int = 1, dtype: torch.dtype = F64) -> tuple[torch.Tensor, torch.Tensor]:
    """States and controls around the model's scales, physical units."""
    g = torch.Generator().manual_seed(seed)
    q = model.q_offset + model.q_scale * torch.randn(batch, model.n, generator=g, dtype=dtype)
    p = model.p_offset + model.p_scale * torch.randn(batch, model.n, generator=g, dtype=dtype)
    u = model.u_offset + model.u_scale * torch.randn(batch, model.m, generator=g, dtype=dtype)
    return torch.cat([q, p], dim=-1), u


def joint_vector_field(x: torch.Tensor, u: torch.Tensor, J: float, B: float, K: float) -> torch.Tensor:
    """J q'' + B q' + K q = u in (q, p = J q') form: (p / J, -K q - B p / J + u)."""
    q, p = x[..., :1], x[..., 1:]
    return torch.cat([p / J, -K * q - B * p / J + u], dim=-1)


# Structure, gradients and exactness in physical coordinates.


@pytest.mark.parametrize("name", FIELD_VARIANTS)
def test_vector_field_passes_gradcheck(name):
    model = make(name)
    x, u = sample(model, batch=3)
    x.requires_grad_(True)
    if model.uses_control:
        u.requires_grad_(True)
        assert torch.autograd.gradcheck(model.vector_field, (x, u))
    else:
        assert torch.autograd.gradcheck(lambda s: model.vector_field(s, u), (x,))


def test_nn_step_passes_gradcheck():
    model = make("nn")
    x, u = sample(model, batch=3)
    assert torch.autograd.gradcheck(lambda s, c: model.step(s, c, 0.01), (x.requires_grad_(), u.requires_grad_()))


@pytest.mark.parametrize("name", ["hnn", "phnn", "structured", "physical", "physical_constant_g", "physical_force",
                                  "hnn_quadratic", "phnn_separable", "structured_quadratic", "structured_softplus"])
def test_field_is_port_hamiltonian_in_physical_units(name):
    """q' = dH/dp and p' = -dH/dq - D dH/dp + G u exactly, with H differentiated from outside."""
    model = make(name)
    x, u = sample(model)
    x = x.clone().requires_grad_()
    (grad,) = torch.autograd.grad(model.hamiltonian(x).sum(), x)
    dh_dq, dh_dp = grad[:, :2], grad[:, 2:]
    q = x.detach()[:, :2]
    d, g = model.dissipation_matrix(q), model.input_matrix(q)
    expected_pdot = -dh_dq - (d @ dh_dp.unsqueeze(-1)).squeeze(-1) + (g @ u.unsqueeze(-1)).squeeze(-1)
    field = model.vector_field(x.detach(), u)
    torch.testing.assert_close(field[:, :2], dh_dp, rtol=1e-12, atol=0)
    torch.testing.assert_close(field[:, 2:], expected_pdot, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("name", PORT_VARIANTS)
def test_energy_balance_dissipates_all_but_the_input_power(name):
    """dH/dt = -q'^T D q' + q'^T G u, so with u = 0 the energy never increases."""
    model = make(name)
    x, u = sample(model, batch=20)
    x_req = x.clone().requires_grad_()
    (grad,) = torch.autograd.grad(model.hamiltonian(x_req).sum(), x_req)
    for control in (u, torch.zeros_like(u)):
        field = model.vector_field(x, control)
        qdot = field[:, :2]
        power_in = (qdot * (model.input_matrix(x[:, :2]) @ control.unsqueeze(-1)).squeeze(-1)).sum(-1)
        dissipated = (qdot * (model.dissipation_matrix(x[:, :2]) @ qdot.unsqueeze(-1)).squeeze(-1)).sum(-1)
        dh_dt = (grad * field).sum(-1)
        tolerance = 1e-12 * float(dh_dt.detach().abs().max())
        torch.testing.assert_close(dh_dt, power_in - dissipated, rtol=1e-10, atol=tolerance)
        assert torch.all(dissipated >= 0)


@pytest.mark.parametrize("name", ["phnn", "structured"])
def test_learned_dissipation_is_psd_and_inverse_mass_pd(name):
    model = make(name)
    x, _ = sample(model, batch=200)
    q = x[:, :2]
    d = model.dissipation_matrix(q)
    torch.testing.assert_close(d, d.transpose(-1, -2))
    assert torch.linalg.eigvalsh(d).min() >= -1e-12 * d.abs().max()
    if name == "structured":
        minv = model.inverse_mass_matrix(q)
        torch.testing.assert_close(minv, minv.transpose(-1, -2))
        assert torch.linalg.eigvalsh(minv).min() > 0


def test_structured_cholesky_diagonal_keeps_its_gradient_far_below_zero():
    from pipeline.learners.structured import positive, positive_slope

    x = torch.linspace(-50, 50, 1001, dtype=F64).requires_grad_()
    value = positive(x)
    assert float(positive(torch.zeros((), dtype=F64))) == 1.0  # L(q) starts at I
    assert torch.all(value > 0)
    torch.testing.assert_close(value * positive(-x), torch.ones_like(x), rtol=1e-12, atol=0)  # closed form
    (slope,) = torch.autograd.grad(value.sum(), x)
    torch.testing.assert_close(positive_slope(x.detach()), slope, rtol=1e-12, atol=0)
    torch.testing.assert_close(slope, value / torch.sqrt(x * x + 4), rtol=1e-12, atol=0)
    # Where the shifted softplus's slope is e^-12.5, this one's is ~1 / x^2: a gradient to come back with.
    assert float(positive_slope(torch.tensor(-13.0, dtype=F64))) > 5e-3
    far = torch.tensor([-20.0, -50.0], dtype=torch.float32)  # float32, the default, far below any raw entry met
    torch.testing.assert_close(positive(far), 2 / (torch.sqrt(far * far + 4) - far), rtol=1e-4, atol=0)
    assert torch.all(positive_slope(far) > 0)


def test_physical_matrices_are_positive_definite():
    model = make("physical")
    for matrix in model.reduced_matrices().values():
        assert torch.linalg.eigvalsh(matrix).min() > 0


@pytest.mark.parametrize("name", PORT_VARIANTS)
def test_controls_drive_port_models(name):
    model = make(name)
    x, u = sample(model)
    with torch.no_grad():
        driven, free = model.step(x, u, 0.01), model.step(x, torch.zeros_like(u), 0.01)
    assert (driven - free).abs().max() > 1e-6 * model.state_scale().min()


def test_hnn_ignores_controls():
    model = make("hnn")
    x, u = sample(model)
    assert not model.uses_control
    assert torch.equal(model.step(x, u, 0.01), model.step(x, torch.zeros_like(u), 0.01))


# The physical structured model against closed forms.

JOINT = {"J": 0.523, "B": 0.847, "K": 1.294}


def test_physical_single_joint_equals_closed_form():
    torch.manual_seed(0)
    config = LearnerConfig(n=1, m=1, constant_g=True)
    model = build("physical", config, dtype=F64)
    model.set_physical_parameters(**JOINT, G=1.0)
    x = torch.randn(64, 2, dtype=F64)
    u = torch.randn(64, 1, dtype=F64)
    torch.testing.assert_close(model.vector_field(x, u), joint_vector_field(x, u, **JOINT), rtol=1e-12, atol=1e-12)
    energy = 0.5 * x[:, 1] ** 2 / JOINT["J"] + 0.5 * JOINT["K"] * x[:, 0] ** 2
    torch.testing.assert_close(model.hamiltonian(x), energy, rtol=1e-12, atol=1e-12)


def test_physical_short_fit_recovers_joint_parameters():
    """From the default start (1 in scaled units, unit scales), derivative data identify J, B, K."""
    torch.manual_seed(0)
    model = build("physical", LearnerConfig(n=1, m=1, constant_g=True), dtype=F64)
    g = torch.Generator().manual_seed(1)
    x = 2 * torch.rand(256, 2, generator=g, dtype=F64) - 1
    u = 2 * torch.rand(256, 1, generator=g, dtype=F64) - 1
    xdot = joint_vector_field(x, u, **JOINT)
    steps = 300
    optimiser = torch.optim.Adam(model.parameters(), lr=0.05)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, steps)
    for _ in range(steps):
        optimiser.zero_grad()
        derivative_loss(model, x, u, xdot).backward()
        optimiser.step()
        schedule.step()
    found = {name: float(value.detach()) for name, value in model.physical_parameters().items() if value.numel() == 1}
    for name, true in JOINT.items():
        assert found[name] == pytest.approx(true, rel=0.05), name
    assert found["G"] == pytest.approx(1.0, rel=0.05)


def test_physical_reduced_matrices_follow_the_constraint():
    model = make("physical_constant_g")  # non-unit scales: parameters must still read back in physical units
    values = {
        "J": [0.008, 0.012, 0.006],
        "K": [1.5, 1.8, 1.1],
        "B": [0.07, 0.09, 0.05],
        "k": [0.3, 0.2],
        "b": [0.02, 0.01],
        "G": [[0.01, -0.01, 0.0], [0.005, 0.0, 0.02]],
    }
    model.set_physical_parameters(**values)
    for name, value in model.physical_parameters().items():
        np.testing.assert_allclose(value.detach().numpy(), values[name], rtol=1e-12)
    a = np.array(CONSTRAINT)

    def coupled(diagonal, weights):
        out = np.diag(diagonal)
        for (i, j), w in zip(((0, 1), (1, 2)), weights, strict=True):
            d = np.zeros(3)
            d[i], d[j] = -1.0, 1.0
            out += w * np.outer(d, d)
        return out

    expected = {
        "M": a.T @ np.diag(values["J"]) @ a,
        "K": a.T @ coupled(values["K"], values["k"]) @ a,
        "D": a.T @ coupled(values["B"], values["b"]) @ a,
    }
    reduced = model.reduced_matrices()
    for name, matrix in expected.items():
        np.testing.assert_allclose(reduced[name].detach().numpy(), matrix, rtol=1e-12, atol=1e-15)
    x, u = sample(model)
    q, p = x[:, :2], x[:, 2:]
    m, k, d = (torch.tensor(expected[n]) for n in "MKD")
    g = torch.tensor(values["G"], dtype=F64)
    qdot = torch.linalg.solve(m, p.T).T
    pdot = -q @ k.T - qdot @ d.T + u @ g.T
    torch.testing.assert_close(model.vector_field(x, u), torch.cat([qdot, pdot], -1), rtol=1e-10, atol=1e-14)


# Integrators.


def test_hnn_midpoint_keeps_its_energy_to_second_order():
    """A random HNN's own H along implicit midpoint: error < 1e-6 over 1000 steps, shrinking as dt^2.

    For a non-quadratic H the symplectic midpoint rule keeps H to O(dt^2) (bounded, oscillating),
    not exactly. RK4 is fourth order, so over such a horizon its error is smaller still; only its
    boundedness is asserted (measured: no drift over 20000 steps either).
    """
    torch.manual_seed(0)
    model = build("hnn", LearnerConfig(n=2, m=1, hidden=(16, 16)), dtype=F64)
    x0 = torch.randn(2, 4, dtype=F64, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        energy_spread = model.hamiltonian(torch.randn(1000, 4, dtype=F64)).std()

    def energy_error(dt: float, steps: int, integrator: str) -> float:
        with torch.no_grad():
            states = rollout(model, x0, torch.zeros(2, steps, 1, dtype=F64), dt, integrator=integrator)
            h = model.hamiltonian(states)
        return float((h - h[:, :1]).abs().max() / energy_spread)

    fine = energy_error(0.003, 1000, "midpoint")
    assert fine < 1e-6
    assert 12.0 < energy_error(0.012, 250, "midpoint") / fine < 20.0  # (0.012 / 0.003)^2 = 16
    assert energy_error(0.003, 1000, "rk4") < 1e-6


def test_midpoint_conserves_a_quadratic_energy_where_rk4_loses_it():
    """Implicit midpoint keeps quadratic invariants exactly; RK4 damps a harmonic oscillator."""
    model = build("physical", LearnerConfig(n=1, m=1, constant_g=True), dtype=F64)
    model.set_physical_parameters(J=JOINT["J"], K=JOINT["K"], B=1e-30, G=1.0)  # B ~ 0: conservative
    x0 = torch.tensor([[0.5, 0.2]], dtype=F64)
    controls = torch.zeros(1, 400, 1, dtype=F64)
    drift = {}
    for integrator in ("midpoint", "rk4"):
        with torch.no_grad():
            h = model.hamiltonian(rollout(model, x0, controls, 0.1, integrator=integrator))[0]
        drift[integrator] = (h - h[0]) / h[0]
    assert float(drift["midpoint"].abs().max()) < 1e-12
    assert bool((drift["rk4"].diff() < 0).all()) and float(drift["rk4"][-1]) < -1e-7  # monotone energy loss


def test_midpoint_solves_the_implicit_equation():
    for dtype, tol in ((F64, 1e-12), (torch.float32, 1e-4)):
        model = make("phnn", dtype=dtype)
        x, u = sample(model, dtype=dtype)
        dt = 0.02
        x1 = model.step(x, u, dt, integrator="midpoint")
        residual = x1 - x - dt * model.vector_field(0.5 * (x + x1), u)
        assert float((residual.detach() / model.state_scale()).abs().max()) < tol


def test_midpoint_jacobian_matches_the_implicit_function_theorem():
    model = make("phnn")
    x, u = sample(model, batch=1)
    dt = 0.01
    jac = torch.autograd.functional.jacobian(lambda s: model.step(s, u, dt, integrator="midpoint"), x)[0, :, 0]
    x1 = model.step(x, u, dt, integrator="midpoint")
    f = torch.autograd.functional.jacobian(lambda s: model.vector_field(s, u), 0.5 * (x + x1))[0, :, 0]
    eye = torch.eye(4, dtype=F64)
    exact = torch.linalg.solve(eye - 0.5 * dt * f, eye + 0.5 * dt * f)
    unit = model.state_scale().unsqueeze(-1) / model.state_scale()  # compare in normalised units
    assert float(((jac - exact) / unit).abs().max()) < 1e-3 * float(((exact - eye) / unit).abs().max())


def test_rk4_matches_the_closed_form_joint():
    model = build("physical", LearnerConfig(n=1, m=1, constant_g=True), dtype=F64)
    model.set_physical_parameters(**JOINT, G=1.0)
    x0 = torch.tensor([[0.5, 0.0]], dtype=F64)
    steps, dt = 200, 0.01
    with torch.no_grad():
        states = rollout(model, x0, torch.zeros(1, steps, 1, dtype=F64), dt)
    w0 = np.sqrt(JOINT["K"] / JOINT["J"])
    zeta = JOINT["B"] / (2 * np.sqrt(JOINT["K"] * JOINT["J"]))
    wd = w0 * np.sqrt(1 - zeta**2)
    t = dt * np.arange(steps + 1)
    q = np.exp(-zeta * w0 * t) * 0.5 * (np.cos(wd * t) + zeta * w0 / wd * np.sin(wd * t))
    np.testing.assert_allclose(states[0, :, 0].numpy(), q, atol=1e-9)


# The shared interface.


@pytest.mark.parametrize("name", list(VARIANTS))
def test_rollout_shapes_and_equals_repeated_steps(name):
    model = make(name)
    x0, _ = sample(model, batch=4)
    controls = torch.stack([sample(model, batch=4, seed=s)[1] for s in range(6)], dim=1)
    integrators = ["rk4"] if name == "nn" else ["rk4", "midpoint"]
    for integrator in integrators:
        states = rollout(model, x0, controls, 0.01, integrator=integrator)
        assert states.shape == (4, 7, 4)
        assert torch.equal(states[:, 0], x0)
        x = x0
        for t in range(6):
            x = model.step(x, controls[:, t], 0.01, integrator=integrator)
            assert torch.equal(states[:, t + 1], x)
        with torch.no_grad():  # the same to rounding (autograd mode may pick other kernels)
            evaluated = rollout(model, x0, controls, 0.01, integrator=integrator)
        assert not evaluated.requires_grad
        torch.testing.assert_close(evaluated, states.detach(), rtol=1e-13, atol=1e-16)


@pytest.mark.parametrize("name", list(VARIANTS))
def test_substeps_split_the_step(name):
    """substeps=2 over dt is two steps of dt / 2 (same control); nn, having no field, ignores it."""
    split, whole = make(name, substeps=2), make(name)
    x, u = sample(split)
    integrators = ["rk4"] if name == "nn" else ["rk4", "midpoint"]
    for integrator in integrators:
        two = whole.step(whole.step(x, u, 0.005, integrator=integrator), u, 0.005, integrator=integrator)
        expected = whole.step(x, u, 0.01) if name == "nn" else two
        torch.testing.assert_close(split.step(x, u, 0.01, integrator=integrator), expected, rtol=1e-14, atol=0)


@pytest.mark.parametrize("name", list(VARIANTS))
def test_initialisation_is_deterministic_under_manual_seed(name):
    first, again, other = make(name, seed=3), make(name, seed=3), make(name, seed=4)
    for key, value in first.state_dict().items():
        assert torch.equal(value, again.state_dict()[key]), key
    differs = [not torch.equal(v, other.state_dict()[k]) for k, v in first.state_dict().items()]
    assert any(differs)


@pytest.mark.parametrize("name", list(VARIANTS))
def test_checkpoint_round_trip_rebuilds_identical_model(name):
    kind, _ = VARIANTS[name]
    model = make(name)
    with torch.no_grad():
        for parameter in model.parameters():
            parameter.add_(0.01 * torch.randn_like(parameter))  # trained weights, not the init
    buffer = io.BytesIO()
    torch.save({"kind": kind, "config": model.config.to_dict(), "state": model.state_dict()}, buffer)
    buffer.seek(0)
    saved = torch.load(buffer, weights_only=True)
    config = LearnerConfig.from_dict(json.loads(json.dumps(saved["config"])))
    assert config == model.config
    rebuilt = build(saved["kind"], config, dtype=F64)
    rebuilt.load_state_dict(saved["state"])
    x, u = sample(model)
    assert torch.equal(rebuilt.step(x, u, 0.01), model.step(x, u, 0.01))
    if model.has_hamiltonian:
        assert torch.equal(rebuilt.hamiltonian(x), model.hamiltonian(x))


@pytest.mark.parametrize("name", list(VARIANTS))
def test_float32_agrees_with_float64(name):
    model64 = make(name)
    model32 = make(name, dtype=torch.float32)
    x, u = sample(model64)
    step64 = model64.step(x, u, 0.01)
    step32 = model32.step(x.float(), u.float(), 0.01)
    assert step32.dtype == torch.float32
    error = ((step32.double() - step64) / model64.state_scale()).abs().max()
    assert error < 1e-4


def _moved_rollout(name: str, device: str, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
    """A float64 CPU model's 5-step rollout, and the same model moved to ``device`` and ``dtype``'s
    (the path ``--device`` and ``--dtype`` take: build, then ``.to()`` and ``reset_constants``)."""
    model = make(name)
    x, u = sample(model, batch=4)
    controls = u.unsqueeze(1).expand(4, 5, 3)
    integrator = "rk4" if name == "nn" else "midpoint"
    reference = rollout(model, x, controls, 0.01, integrator=integrator)
    moved = model.to(device=device, dtype=dtype)
    moved.reset_constants()
    other = rollout(moved, x.to(device, dtype), controls.to(device, dtype), 0.01, integrator=integrator)
    assert other.device.type == torch.device(device).type and other.dtype == dtype
    return reference, other.cpu().double()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@pytest.mark.parametrize("name", list(VARIANTS))
def test_cuda_agrees_with_cpu(name):
    on_cpu, on_cuda = _moved_rollout(name, "cuda", F64)
    torch.testing.assert_close(on_cuda, on_cpu, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("name", list(VARIANTS))
def test_a_moved_float32_model_rolls_out_like_float64(name):
    """The CPU-side counterpart of the CUDA test: the same move and rollout (implicit midpoint for
    the fields), to float32; five steps agree to float32's precision in units of the state scales."""
    model = make(name)
    reference, moved = _moved_rollout(name, "cpu", torch.float32)
    error = ((moved - reference) / model.state_scale()).abs().max()
    assert 0 < error < 1e-4


# Losses.


@pytest.mark.parametrize("name", FIELD_VARIANTS)
def test_derivative_loss_is_in_units_of_the_rate_scales(name):
    model = make(name)
    x, u = sample(model)
    xdot = model.vector_field(x, u).detach()
    assert derivative_loss(model, x, u, xdot).item() == 0.0
    assert derivative_loss(model, x, u, xdot + model.rate_scale()).item() == pytest.approx(1.0, rel=1e-9)
    assert model.objective == "derivative"


@pytest.mark.parametrize("name", list(VARIANTS))
def test_state_losses_are_normalised_and_train(name):
    model = make(name)
    x, u = sample(model, batch=3)
    x_next = model.step(x, u, 0.01).detach()
    assert next_state_loss(model, x, u, x_next + model.state_scale(), 0.01).item() == pytest.approx(1.0, rel=1e-9)
    x_seq = torch.stack([x, x_next, x_next], dim=1)
    u_seq = torch.stack([u, u], dim=1)
    rollout_loss(model, x_seq, u_seq, 0.01).backward()
    untrained = {n for n, p in model.named_parameters() if p.grad is None or not bool(p.grad.abs().max() > 0)}
    # An energy's additive constant does not enter the dynamics, so only that bias gets no gradient.
    assert untrained <= {"energy_net.4.bias", "potential_net.4.bias", "kinetic_net.4.bias",
                         "potential_net.heads.potential.bias", "energy_net.heads.potential.bias"}


def test_nn_trains_on_next_states():
    model = make("nn")
    assert not model.has_vector_field and model.objective == "next_state"
    x, u = sample(model)
    with pytest.raises(NotImplementedError, match="no vector field"):
        model.vector_field(x, u)
    with pytest.raises(NotImplementedError, match="no vector field"):
        derivative_loss(model, x, u, x)
    with pytest.raises(NotImplementedError, match="no Hamiltonian"):
        model.hamiltonian(x)


# Scales.


def test_fit_scales_on_a_harmonic_oscillator():
    w, amplitude, inertia = 2.5, 0.8, 0.01
    t = np.linspace(0, 20, 4001)
    q = amplitude * np.sin(w * t)[:, None] + 0.3
    qdot = amplitude * w * np.cos(w * t)[:, None]
    p, pdot = inertia * qdot, -inertia * amplitude * w**2 * np.sin(w * t)[:, None]
    u = np.stack([np.full_like(t, 5.0), 100 * np.cos(3 * t)], axis=-1)  # a constant control column
    scales = fit_scales(q, p, u, qdot, pdot, dt=0.005)
    assert scales.t_scale == pytest.approx(1 / w, rel=1e-2)
    assert scales.q_scale[0] == pytest.approx(amplitude / np.sqrt(2), rel=1e-2)
    assert scales.q_offset[0] == pytest.approx(0.3, abs=1e-3)
    assert scales.u_scale[0] == pytest.approx(1e-3 * scales.u_scale[1])  # floored, not zero
    from_torch = fit_scales(*(torch.from_numpy(a) for a in (q, p, u, qdot, pdot)), dt=0.005)
    assert from_torch == scales
    assert fit_scales(q, p, u, qdot, pdot, dt=0.005, t_scale=2.0).t_scale == 2.0
    assert Scales.from_dict(json.loads(json.dumps(scales.to_dict()))) == scales


def test_fit_scales_rejects_bad_data():
    q = np.zeros((10, 2))
    with pytest.raises(ValueError, match="trailing dimension 2"):
        fit_scales(q, np.zeros((10, 3)), np.zeros((10, 1)), q, q, dt=0.01)
    with pytest.raises(ValueError, match="as many samples"):
        fit_scales(q, q, np.zeros((9, 1)), q, q, dt=0.01)
    with pytest.raises(ValueError, match="positive finite record interval"):
        fit_scales(q, q, np.zeros((10, 1)), q, q, dt=0.0)
    with pytest.raises(ValueError, match="pass t_scale"):
        fit_scales(q, q, np.zeros((10, 1)), q, q, dt=0.01)


# Validation at the boundary.


def test_bad_inputs_are_rejected_with_clear_messages():
    model = make("phnn")
    x, u = sample(model)
    with pytest.raises(ValueError, match=r"expected x of shape \(\.\.\., 4\)"):
        model.step(x[:, :3], u, 0.01)
    with pytest.raises(ValueError, match=r"expected u of shape \(5, 3\)"):
        model.vector_field(x, u[:, :2])
    with pytest.raises(ValueError, match="expected x of dtype torch.float64"):
        model.step(x.float(), u, 0.01)
    with pytest.raises(ValueError, match="expected x to be a torch.Tensor"):
        model.step(x.numpy(), u, 0.01)
    with pytest.raises(ValueError, match="positive finite dt"):
        model.step(x, u, -0.01)
    with pytest.raises(ValueError, match="expected integrator among"):
        model.step(x, u, 0.01, integrator="euler")
    with pytest.raises(ValueError, match=r"expected controls of shape \(5, T, 3\)"):
        rollout(model, x, u.unsqueeze(0), 0.01)
    with pytest.raises(ValueError, match=r"expected x0 of shape \(B, 4\)"):
        rollout(model, x[0], u.unsqueeze(1), 0.01)
    with pytest.raises(ValueError, match="expected xdot_true of shape"):
        derivative_loss(model, x, u, x[:, :2])
    with pytest.raises(ValueError, match="expected a Learner"):
        rollout(torch.nn.Linear(4, 4), x, u.unsqueeze(1), 0.01)


def test_bad_configs_are_rejected_with_clear_messages():
    known = "expected one of nn, node, accel, hnn, phnn, structured, physical"
    with pytest.raises(ValueError, match=f"unknown learner kind 'lstm'; {known}"):
        build("lstm", LearnerConfig(n=1, m=1))
    assert list(LEARNERS) == ["nn", "node", "accel", "hnn", "phnn", "structured", "physical"]
    with pytest.raises(ValueError, match="integrator 'rk4' for nn"):
        build("nn", LearnerConfig(n=1, m=1, integrator="midpoint"))
    with pytest.raises(ValueError, match="n \\(degrees of freedom\\) >= 1"):
        LearnerConfig(n=0, m=1)
    with pytest.raises(ValueError, match="activation among"):
        LearnerConfig(n=1, m=1, activation="relu")
    with pytest.raises(ValueError, match="scales for n=2, m=1"):
        LearnerConfig(n=2, m=1, scales=Scales.unit(1, 1))
    with pytest.raises(ValueError, match="coupling indices in \\[0, 3\\)"):
        LearnerConfig(n=2, m=1, couplings=((0, 3),), constraint_matrix=CONSTRAINT)
    with pytest.raises(ValueError, match="full column rank"):
        LearnerConfig(n=2, m=1, constraint_matrix=((1.0, 2.0), (2.0, 4.0)))
    with pytest.raises(ValueError, match="unknown \\['widths'\\]"):
        LearnerConfig.from_dict({"n": 1, "m": 1, "widths": [3]})
    with pytest.raises(ValueError, match="positive q_scale"):
        Scales(q_scale=(0.0,), p_scale=(1.0,), u_scale=(1.0,))
    model = make("physical")
    with pytest.raises(ValueError, match="physical parameter names among"):
        model.set_physical_parameters(mass=1.0)
    with pytest.raises(ValueError, match="expected 3 values \\(or one\\) for J"):
        model.set_physical_parameters(J=[1.0, 2.0])
    with pytest.raises(ValueError, match="positive finite K"):
        model.set_physical_parameters(K=-1.0)
    with pytest.raises(ValueError, match="constant_g=True to set G"):
        model.set_physical_parameters(G=1.0)
    assert not hasattr(make("structured"), "physical_parameters")  # the neural model has none to report


def test_every_kind_carries_its_metadata_on_its_class():
    for kind, cls in LEARNERS.items():
        assert cls.kind == kind and cls.default_lr > 0
        assert cls.objective == ("derivative" if cls.has_vector_field else "next_state")
    families: dict[str, list[str]] = {}
    for kind, cls in LEARNERS.items():
        families.setdefault(cls.family, []).append(kind)
    # the MuJoCo-backed kinds (sysid, residual) are kinds of their own, not torch learners
    assert families == {"plain": ["nn", "node", "accel"], "hamiltonian": ["hnn", "phnn", "structured"],
                        "physical": ["physical"]}


@pytest.mark.parametrize("activation", ["tanh", "softplus", "silu", "gelu"])
def test_explicit_mlp_backpropagation_equals_autograd(activation):
    from pipeline.learners.config import ACTIVATION_NAMES
    from pipeline.learners.mlp import mlp, mlp_forward, mlp_vjp

    assert activation in ACTIVATION_NAMES
    torch.manual_seed(0)
    net = mlp(3, 4, (8, 8), activation).double()
    z = (4 * torch.randn(6, 3, dtype=F64)).requires_grad_()  # spans softplus's linear region too
    cotangent = torch.randn(6, 4, dtype=F64)
    out, tape = mlp_forward(net, z)
    torch.testing.assert_close(out, net(z), rtol=0, atol=0)
    (expected,) = torch.autograd.grad((net(z) * cotangent).sum(), z)
    torch.testing.assert_close(mlp_vjp(net, tape, cotangent), expected, rtol=1e-12, atol=1e-14)
    assert torch.autograd.gradcheck(lambda x: mlp_vjp(net, mlp_forward(net, x)[1], cotangent), (z,))


def test_derived_scales_follow_the_buffers_through_moves_and_loads():
    model = make("phnn")
    x, u = sample(model)
    before = model.step(x, u, 0.01)
    other = make("phnn", seed=1, scales=Scales.unit(2, 3))
    other.state_scale()  # cached for the unit scales
    other.load_state_dict(model.state_dict())  # loads the first model's scales too
    torch.testing.assert_close(other.step(x, u, 0.01), before, rtol=0, atol=0)
    moved = model.to(torch.float32)
    assert moved.state_scale().dtype == torch.float32 and moved.energy_scale().dtype == torch.float32


def test_learned_energy_gradient_by_autograd_works_in_inference_mode():
    from pipeline.learners.hamiltonian import energy_gradient

    q, p = torch.randn(4, 2, dtype=F64), torch.randn(4, 2, dtype=F64)
    with torch.inference_mode():
        dq, dp = energy_gradient(lambda a, b: (a**2).sum(-1) + 3 * (b**2).sum(-1), q, p)
    torch.testing.assert_close(dq, 2 * q)
    torch.testing.assert_close(dp, 6 * p)


def test_quadratic_init_starts_the_energy_near_a_harmonic_oscillator():
    model = make("hnn_quadratic")
    x, _ = sample(model, batch=200)
    z = model.normalised_inputs(x)
    quadratic = 0.5 * (z**2).sum(-1) * model.energy_scale()  # S = I at the start
    h = model.hamiltonian(x).detach()
    # the MLP's last layer starts small: H is the quadratic form up to a residual well below it
    assert float(((h - quadratic) ** 2).mean().sqrt()) < 0.2 * float((quadratic**2).mean().sqrt())
    separable = make("phnn_separable")
    q, p = sample(separable)[0].split(2, dim=-1)
    with torch.no_grad():  # H(q, p) = T(p) + V(q): changing p leaves dH/dq alone
        dq_a, _ = separable._energy_gradient(q, p)
        dq_b, _ = separable._energy_gradient(q, p + 0.01)
    torch.testing.assert_close(dq_a, dq_b, rtol=0, atol=0)


def test_accel_is_second_order_with_the_velocity_exact():
    model = make("accel")
    assert model.state == "velocity" and model.family == "plain" and not model.has_hamiltonian
    x, u = sample(model)
    field = model.vector_field(x, u)
    torch.testing.assert_close(field[:, :2], x[:, 2:], rtol=0, atol=0)  # q' is the state's velocity itself
    pushed = model.vector_field(x, u + model.u_scale)
    assert not torch.equal(pushed[:, 2:], field[:, 2:])  # the controls drive the acceleration


# The least-squares start of the physical model.


def test_least_squares_init_recovers_known_parameters_exactly():
    """Samples of the model's own equations (u = 0, a constant force) give back its parameters."""
    from pipeline.learners import least_squares_init

    config = LearnerConfig(**{**PHYSICAL, "constant_force": True})
    true = {"J": [0.5, 0.2, 0.05], "K": [1.5, 0.8, 0.3], "B": [0.1, 0.05, 0.02], "k": [0.3, 0.2], "b": [0.02, 0.01],
            "f": [0.1, -0.05]}
    model = build("physical", dataclasses.replace(config, physical_init=true), dtype=F64)
    g = torch.Generator().manual_seed(0)
    x = torch.randn(400, 4, generator=g, dtype=F64)
    u = torch.zeros(400, 3, dtype=F64)
    xdot = model.vector_field(x, u).detach()
    got = least_squares_init(config, x.numpy(), xdot.numpy(), u.numpy())
    # the guesses were applied in float32 (LearnerConfig.physical_init): the data's truth is the model's
    true = {name: value.detach().reshape(-1).tolist() for name, value in model.physical_parameters().items()}
    # q3 = 0.7 q2 ties joints 2 and 3: only their reduced combination is identifiable, so compare
    # the model built from the fit, and the separately identifiable joint 1 and coupling (0, 1).
    from pipeline.learners.physical import coupled_matrix, incidence_matrix, reduce

    a, c = torch.tensor(CONSTRAINT, dtype=F64), incidence_matrix(config.couplings, 3)
    def reduced(values, diagonal, weights):
        w = torch.tensor(values[weights], dtype=F64) if weights else torch.zeros(2, dtype=F64)
        return reduce(coupled_matrix(torch.tensor(values[diagonal], dtype=F64), w, c), a)

    for diagonal, weights in (("J", None), ("K", "k"), ("B", "b")):
        torch.testing.assert_close(reduced(got, diagonal, weights), reduced(true, diagonal, weights),
                                   rtol=1e-9, atol=1e-12)
    for name in ("J", "K", "B"):
        assert got[name][0] == pytest.approx(true[name][0], rel=1e-9)
    assert got["k"][0] == pytest.approx(true["k"][0], rel=1e-9) and got["b"][0] == pytest.approx(true["b"][0], rel=1e-9)
    assert got["f"] == pytest.approx(true["f"], rel=1e-9)


def test_least_squares_init_needs_unforced_samples():
    from pipeline.learners import least_squares_init

    config = LearnerConfig(**PHYSICAL)
    x, xdot, u = np.ones((500, 4)), np.ones((500, 4)), np.ones((500, 3))
    with pytest.raises(ValueError, match="at least 100 unforced samples .* has 0: train with --init random"):
        least_squares_init(config, x, xdot, u)
    with pytest.raises(ValueError, match="finite training data"):
        least_squares_init(config, x * np.nan, xdot, u)


def test_the_weak_form_start_recovers_the_free_dynamics_from_angles_alone():
    """Free responses of the model itself (angles only, no rate or momentum) give back M^-1 K, M^-1 D and M^-1 f, the
    mechanics up to their common scale, which is put at the scales' unit of inertia."""
    from pipeline.learners import rollout, weak_form_least_squares_init
    from pipeline.learners.physical import reference_values

    config = LearnerConfig(**{**PHYSICAL, "constant_force": True})
    true = {"J": [0.5, 0.2, 0.05], "K": [1.5, 0.8, 0.3], "B": [0.1, 0.05, 0.02], "k": [0.3, 0.2], "b": [0.02, 0.01],
            "f": [0.1, -0.05]}
    model = build("physical", dataclasses.replace(config, physical_init=true), dtype=F64)
    x0 = torch.randn(6, 4, generator=torch.Generator().manual_seed(0), dtype=F64)
    with torch.no_grad():
        q = rollout(model, x0, torch.zeros(6, 400, 3, dtype=F64), 0.01)[..., :2]
    got = weak_form_least_squares_init(config, q.numpy(), np.zeros((6, 401, 3)), 0.01)
    fitted = build("physical", dataclasses.replace(config, physical_init=got), dtype=F64)

    def free_dynamics(m):
        matrices = {k: v.detach() for k, v in m.reduced_matrices().items()}
        force = m.physical_parameters()["f"].detach()
        return matrices["M"], [torch.linalg.solve(matrices["M"], x) for x in (matrices["K"], matrices["D"], force)]

    (mass, ours), (_, theirs) = free_dynamics(fitted), free_dynamics(model)
    for a, b in zip(ours, theirs, strict=True):
        torch.testing.assert_close(a, b, rtol=2e-5, atol=1e-8)
    unit = reference_values(fitted.q_scale, fitted.p_scale, fitted.t_scale)["J"]  # where the random start puts J
    assert float(torch.trace(mass)) / 2 == pytest.approx(float(unit), rel=1e-6)
    with pytest.raises(ValueError, match="unforced samples .* in stretches of 41 records; the training split has 0"):
        weak_form_least_squares_init(config, q.numpy(), np.ones((6, 401, 3)), 0.01)
