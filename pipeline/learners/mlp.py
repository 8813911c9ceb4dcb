"""The multilayer perceptron every learner is made of, and its explicit vector-Jacobian product."""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import nn
from torch.nn import functional

_ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "softplus": nn.Softplus, "silu": nn.SiLU, "gelu": nn.GELU}


def _linear(w_in: int, w_out: int, gain: float) -> nn.Linear:
    linear = nn.Linear(w_in, w_out)
    nn.init.xavier_uniform_(linear.weight, gain=gain)
    nn.init.zeros_(linear.bias)
    return linear


def _hidden_gain(activation: str) -> float:
    return nn.init.calculate_gain("tanh") if activation == "tanh" else 1.0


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
    gain = _hidden_gain(activation)
    layers: list[nn.Module] = []
    for index, (w_in, w_out) in enumerate(zip(widths[:-1], widths[1:], strict=True)):
        last = index == len(widths) - 2
        layers.append(_linear(w_in, w_out, out_gain if last else gain))
        if not last:
            layers.append(_ACTIVATIONS[activation]())
    return nn.Sequential(*layers)


def trunk(n_in: int, hidden: tuple[int, ...], activation: str) -> nn.Sequential:
    """``mlp``'s hidden layers alone, each followed by its activation: the shared body of ``Heads``."""
    widths = (n_in, *hidden)
    layers: list[nn.Module] = []
    for w_in, w_out in zip(widths[:-1], widths[1:], strict=True):
        layers += [_linear(w_in, w_out, _hidden_gain(activation)), _ACTIVATIONS[activation]()]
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
            # tanh's in one kernel, g (1 - y^2), which autograd differentiates again as it does tanh's own
            g = torch.ops.aten.tanh_backward(g, y) if isinstance(layer, nn.Tanh) else g * _slope(layer, x, y)
    return g


class Heads(nn.Module):
    """Several outputs of one input as linear heads on one ``trunk``: ``mlp``s that share their hidden layers.

    The q-dependent terms of a port-Hamiltonian model are heads of trunks rather than an MLP each
    (``hamiltonian.energy_heads``: Minv(q)'s factor and V(q); ``hamiltonian.port_heads``: D's factor and
    G(q)): each term gets the hidden features of one plain network, a field evaluation runs each trunk's
    hidden layers once, and the energy's gradient goes back through its trunk once for all the energy
    heads together (``vjp``).

    A head may be spread onto a wider output by a constant 0/1 matrix (``spread``): a lower triangle's
    entries onto a square matrix, say, so that the batch never goes through an index operation (the
    spread acts on the head's weights, once per evaluation).

    Args:
        n_in: input width.
        hidden: the trunk's hidden widths (empty: the heads are affine maps of the input).
        activation: a name in ``config.ACTIVATION_NAMES``.
        heads: {name: (width, Xavier gain)} of each head, in the order their weights are drawn.
        spread: {name: (wide, width) matrix} for the heads whose outputs are spread.
    """

    def __init__(self, n_in: int, hidden: tuple[int, ...], activation: str,
                 heads: dict[str, tuple[int, float]], spread: dict[str, torch.Tensor] | None = None) -> None:
        super().__init__()
        self.trunk = trunk(n_in, hidden, activation)
        width = hidden[-1] if hidden else n_in
        self.heads = nn.ModuleDict({name: _linear(width, w, gain) for name, (w, gain) in heads.items()})
        self.spread_names = tuple(spread or ())
        for name, matrix in (spread or {}).items():
            self.register_buffer(f"spread_{name}", matrix.to(torch.get_default_dtype()), persistent=False)

    def _weights(self, name: str) -> tuple[torch.Tensor, torch.Tensor]:
        head = self.heads[name]
        if name not in self.spread_names:
            return head.weight, head.bias
        spread = getattr(self, f"spread_{name}")
        return spread @ head.weight, spread @ head.bias

    def forward(self, z: torch.Tensor, names: tuple[str, ...] | None = None) -> tuple[dict[str, torch.Tensor], Any]:
        """The heads' outputs at z (..., n_in) ({name: (..., width)}; ``names`` only, if given) and the
        tape ``vjp`` needs."""
        h, tape = mlp_forward(self.trunk, z)
        weights = {name: self._weights(name) for name in self.heads if names is None or name in names}
        out = {name: functional.linear(h, w, b) for name, (w, b) in weights.items()}
        return out, (tape, weights)

    def vjp(self, tape: Any, cotangents: dict[str, torch.Tensor]) -> torch.Tensor:
        """The sum over heads of cotangent^T d head / d z, (..., n_in), in one pass through the trunk."""
        trunk_tape, weights = tape
        g = sum(c @ weights[name][0] for name, c in cotangents.items())
        return mlp_vjp(self.trunk, trunk_tape, g)
