"""The multilayer perceptron every learner is made of, and its explicit vector-Jacobian product."""

from __future__ import annotations

import math

import torch
from torch import nn

_ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "softplus": nn.Softplus, "silu": nn.SiLU, "gelu": nn.GELU}


def mlp(n_in: int, n_out: int, hidden: tuple[int, ...], activation: str, *, out_gain: float = 1.0) -> nn.Sequential:
    """A fully connected network n_in -> hidden... -> n_out with a linear output layer.

    Weights are Xavier-uniform (gain 5/3 for tanh, else 1) and biases zero, drawn from torch's global
    generator in layer order, so a model is reproducible from ``torch.manual_seed``. Xavier keeps
    the activations' variance O(1) through the layers given O(1) (normalised) inputs.

    Args:
        n_in: input width.
        n_out: output width.
        hidden: hidden widths; empty gives a single affine layer.
        activation: a name in ``config.ACTIVATION_NAMES``.
        out_gain: Xavier gain of the output layer; below 1 starts the output near its bias (zero).
    """
    widths = (n_in, *hidden, n_out)
    gain = nn.init.calculate_gain("tanh") if activation == "tanh" else 1.0
    layers: list[nn.Module] = []
    for index, (w_in, w_out) in enumerate(zip(widths[:-1], widths[1:], strict=True)):
        linear = nn.Linear(w_in, w_out)
        last = index == len(widths) - 2
        nn.init.xavier_uniform_(linear.weight, gain=out_gain if last else gain)
        nn.init.zeros_(linear.bias)
        layers.append(linear)
        if not last:
            layers.append(_ACTIVATIONS[activation]())
    return nn.Sequential(*layers)


Tape = list[tuple[nn.Module, torch.Tensor, torch.Tensor]]


def _slope(activation: nn.Module, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """d activation(x) / dx, elementwise, given its input x and output y."""
    if isinstance(activation, nn.Tanh):
        return 1 - y * y
    if isinstance(activation, nn.Softplus):  # beta 1; linear above its threshold, as torch's own
        return torch.where(x * activation.beta > activation.threshold, torch.ones_like(x),
                           torch.sigmoid(x * activation.beta))
    if isinstance(activation, nn.SiLU):
        s = torch.sigmoid(x)
        return s * (1 + x * (1 - s))
    if isinstance(activation, nn.GELU) and activation.approximate == "none":
        return 0.5 * (1 + torch.erf(x * math.sqrt(0.5))) + x * torch.exp(-0.5 * x * x) / math.sqrt(2 * math.pi)
    raise ValueError(f"expected an activation among {tuple(_ACTIVATIONS)}, got {activation!r}")


def mlp_forward(net: nn.Sequential, z: torch.Tensor) -> tuple[torch.Tensor, Tape]:
    """The network's output at z (..., n_in) and the tape ``mlp_vjp`` needs to differentiate it."""
    tape: Tape = []
    h = z
    for layer in net:
        out = layer(h)
        if not isinstance(layer, nn.Linear):
            tape.append((layer, h, out))
        h = out
    return h, tape


def mlp_vjp(net: nn.Sequential, tape: Tape, cotangent: torch.Tensor) -> torch.Tensor:
    """cotangent^T d net / d z at the tape's input: explicit backpropagation, (..., n_out) -> (..., n_in).

    The Hamiltonian learners need dH/dx of an MLP energy at every field evaluation. By autograd that
    is a backward pass per evaluation (and a double backward in training); written out it is a few
    matrix products, which cost no graph under ``no_grad`` and which autograd differentiates once
    when training. Linear layers map y = x W^T + b, so the cotangent goes back as g W.
    """
    activations = list(tape)
    g = cotangent
    for layer in reversed(net):
        if isinstance(layer, nn.Linear):
            g = g @ layer.weight
        else:
            _, x, y = activations.pop()
            g = g * _slope(layer, x, y)
    return g
