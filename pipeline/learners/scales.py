"""Per-coordinate scales that nondimensionalise the learners' inputs and outputs.

The finger and hand mix magnitudes that differ by orders of magnitude (inertias ~0.002-0.02 kg m^2,
momenta ~1e-2 N m s, tensions up to 200 N). Networks see ``(q - q_offset) / q_scale`` and so on, and
their outputs are multiplied back into physical units, so every network works with O(1) numbers
while the learned dynamics stay in physical units (rad, N m s, s).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch

ArrayLike = np.ndarray | torch.Tensor | Sequence[float]


def _float_tuple(values: Any, name: str) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in values)
    except TypeError as err:
        raise ValueError(f"expected {name} to be a sequence of numbers, got {values!r}") from err
    if not all(math.isfinite(v) for v in out):
        raise ValueError(f"expected finite {name}, got {out}")
    return out


def _positive_tuple(values: Any, name: str) -> tuple[float, ...]:
    out = _float_tuple(values, name)
    if not all(v > 0 for v in out):
        raise ValueError(f"expected positive {name}, got {out}")
    return out


def _offsets(values: Any, like: tuple[float, ...], name: str) -> tuple[float, ...]:
    if values is None:
        return tuple(0.0 for _ in like)
    out = _float_tuple(values, name)
    if len(out) != len(like):
        raise ValueError(f"expected {name} of length {len(like)} (as its scale), got {len(out)}")
    return out


@dataclasses.dataclass(frozen=True)
class Scales:
    """Scales and offsets of a data set, in physical units, as plain floats (JSON-serialisable).

    Attributes:
        q_scale: (n,) joint-angle scale (rad).
        p_scale: (n,) canonical-momentum scale (N m s for hinges).
        u_scale: (m,) control scale (N for tendon tensions, N m for joint torques).
        t_scale: time scale (s): a typical time for the state to change by one scale.
        q_offset: (n,) subtracted from q before it enters a network (rad); ``None`` means zeros.
        p_offset: (n,) subtracted from p before it enters a free-form network; ``None`` means zeros.
        u_offset: (m,) subtracted from u before it enters a free-form network; ``None`` means zeros.

    Offsets only shift network inputs. Where structure requires it they are not used: the
    structured model's kinetic energy is quadratic in ``p / p_scale`` and the input force
    ``G(q) u`` is linear in ``u / u_scale``, so that zero momentum is rest and zero control is no
    force.
    """

    q_scale: tuple[float, ...]
    p_scale: tuple[float, ...]
    u_scale: tuple[float, ...]
    t_scale: float = 1.0
    q_offset: tuple[float, ...] | None = None
    p_offset: tuple[float, ...] | None = None
    u_offset: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        # Normalise once here (lists from JSON, numpy floats) so that equality and hashing work.
        q_scale = _positive_tuple(self.q_scale, "q_scale")
        p_scale = _positive_tuple(self.p_scale, "p_scale")
        u_scale = _positive_tuple(self.u_scale, "u_scale")
        if len(p_scale) != len(q_scale):
            raise ValueError(f"expected p_scale of length {len(q_scale)} (as q_scale), got {len(p_scale)}")
        t_scale = float(self.t_scale)
        if not (math.isfinite(t_scale) and t_scale > 0):
            raise ValueError(f"expected a positive finite t_scale (s), got {self.t_scale!r}")
        values = {
            "q_scale": q_scale,
            "p_scale": p_scale,
            "u_scale": u_scale,
            "t_scale": t_scale,
            "q_offset": _offsets(self.q_offset, q_scale, "q_offset"),
            "p_offset": _offsets(self.p_offset, p_scale, "p_offset"),
            "u_offset": _offsets(self.u_offset, u_scale, "u_offset"),
        }
        for key, value in values.items():
            object.__setattr__(self, key, value)

    @property
    def n(self) -> int:
        """Degrees of freedom."""
        return len(self.q_scale)

    @property
    def m(self) -> int:
        """Number of controls."""
        return len(self.u_scale)

    @classmethod
    def unit(cls, n: int, m: int) -> Scales:
        """Scales of one in physical units (no nondimensionalisation), zero offsets."""
        return cls(q_scale=(1.0,) * n, p_scale=(1.0,) * n, u_scale=(1.0,) * m, t_scale=1.0)

    def to_dict(self) -> dict[str, Any]:
        """Plain-type dict (lists and floats), for JSON or ``torch.save`` with ``weights_only`` loading."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Scales:
        """Inverse of ``to_dict``.

        Raises:
            ValueError: unknown or missing keys, or invalid values.
        """
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"expected Scales keys among {sorted(known)}, got unknown {unknown}")
        try:
            return cls(**data)
        except TypeError as err:
            raise ValueError(f"expected Scales keys q_scale, p_scale, u_scale, got {sorted(data)}") from err


def _as_matrix(values: ArrayLike, name: str, width: int | None = None) -> np.ndarray:
    """Any (..., d) array as float64 (N, d)."""
    if isinstance(values, torch.Tensor):
        values = values.detach().cpu().double().numpy()
    array = np.asarray(values, dtype=np.float64)
    if array.ndim == 0:
        raise ValueError(f"expected {name} of shape (..., d), got a scalar")
    if width is not None and array.shape[-1] != width:
        raise ValueError(f"expected {name} with trailing dimension {width}, got shape {array.shape}")
    array = array.reshape(-1, array.shape[-1])
    if array.shape[0] == 0:
        raise ValueError(f"expected at least one sample of {name}, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"expected finite {name}, got NaN or inf")
    return array


def floored_std(values: np.ndarray, rel_floor: float = 1e-3) -> np.ndarray:
    """Per-column standard deviation, floored so that nearly constant columns do not blow up.

    Each column's std is raised to at least ``rel_floor`` times the group's largest std, since a
    column that barely varies carries no scale of its own; a group that does not vary at all (for
    example controls that are zero throughout) gets scale 1 in physical units.

    Args:
        values: (N, d) samples.
        rel_floor: floor relative to the largest column std.

    Returns:
        (d,) positive scales.
    """
    std = values.std(axis=0)
    largest = float(std.max()) if std.size else 0.0
    if largest <= 0.0:
        return np.ones_like(std)
    return np.maximum(std, rel_floor * largest)


def _time_scale(q, p, qdot, pdot, dt: float) -> float:
    """Geometric mean of std(q_i)/std(q'_i) and std(p_i)/std(p'_i) over coordinates that move.

    For a harmonic oscillator of angular frequency w both ratios equal 1/w. The result is kept at
    least ``dt``: the data cannot resolve anything faster than its record interval.
    """
    ratios = []
    for x, xdot in ((q, qdot), (p, pdot)):
        sx, sxdot = x.std(axis=0), xdot.std(axis=0)
        moving = (sx > 0) & (sxdot > 0)
        ratios.extend(sx[moving] / sxdot[moving])
    if not ratios:
        raise ValueError("expected some coordinate with nonzero spread in both q and q' (or p and p'), got none;"
                         " pass t_scale explicitly (for example 1 / natural angular frequency)")
    return max(float(np.exp(np.mean(np.log(ratios)))), dt)


def fit_scales(
    q: ArrayLike,
    p: ArrayLike,
    u: ArrayLike,
    qdot: ArrayLike,
    pdot: ArrayLike,
    dt: float,
    *,
    t_scale: float | None = None,
    rel_floor: float = 1e-3,
) -> Scales:
    """Scales and offsets from training data (numpy or torch, any leading shape).

    Args:
        q: (..., n) joint angles (rad).
        p: (..., n) canonical momenta (N m s).
        u: (..., m) controls (N or N m).
        qdot: (..., n) q' (rad/s).
        pdot: (..., n) p' (N m).
        dt: record interval (s); the lower bound of the inferred time scale.
        t_scale: time scale (s) to use instead of inferring it, e.g. 1 / natural angular frequency.
        rel_floor: per-group relative floor of the scales (see ``floored_std``).

    Returns:
        Scales with std-based scales, mean offsets and the time scale.

    Raises:
        ValueError: inconsistent shapes, non-finite values, or a non-positive ``dt``.
    """
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"expected a positive finite record interval dt (s), got {dt!r}")
    q = _as_matrix(q, "q")
    n = q.shape[1]
    p, qdot, pdot = (_as_matrix(a, name, n) for a, name in ((p, "p"), (qdot, "qdot"), (pdot, "pdot")))
    u = _as_matrix(u, "u")
    for name, array in (("p", p), ("u", u), ("qdot", qdot), ("pdot", pdot)):
        if array.shape[0] != q.shape[0]:
            raise ValueError(f"expected {name} with as many samples as q ({q.shape[0]}), got {array.shape[0]}")
    time = _time_scale(q, p, qdot, pdot, dt) if t_scale is None else float(t_scale)
    return Scales(
        q_scale=tuple(floored_std(q, rel_floor)),
        p_scale=tuple(floored_std(p, rel_floor)),
        u_scale=tuple(floored_std(u, rel_floor)),
        t_scale=time,
        q_offset=tuple(q.mean(axis=0)),
        p_offset=tuple(p.mean(axis=0)),
        u_offset=tuple(u.mean(axis=0)),
    )
