"""The multilayer perceptron every learner is made of."""

from __future__ import annotations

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
