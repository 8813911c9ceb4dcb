"""Identified physical parameters against the compiled MJCF, and what the data can identify at all.

In reduced coordinates only A^T X A is identifiable: joints an equality ties together enter it
only in combination. Which parameters are separately identifiable is read off the constraint
matrix A, never from joint names.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import mujoco
import numpy as np
import torch

from pipeline.evaluation.metrics import percent_error
from pipeline.learners.physical import coupled_matrix, incidence_matrix
from pipeline.sim.models import couplings, joint_parameters


def parameter_comparison(identified: Mapping[str, Sequence[float]], mj: mujoco.MjModel,
                         independent: Sequence[str], constraint_matrix: np.ndarray | None) -> dict[str, Any]:
    """Identified J, K, B (per joint) and k, b (per coupling) against the compiled MJCF.

    Args:
        identified: run.json ``identified`` (J, K, B per full joint in joint order; k, b per coupling).
        mj: the compiled model.
        independent: names of the independent joints (kept for the record; identifiability is read off A).
        constraint_matrix: (n_full, n) A of the run's coordinates, or ``None`` for full coordinates.

    Returns:
        ``parameters``: rows {parameter, element, unit, true, identified, error_pct, dependent};
        ``reduced``: relative Frobenius error (%) of A^T X A for X = M, K, D, the identifiable part.
    """
    joints = joint_parameters(mj)
    pairs_named = couplings(mj)
    names = [j.name for j in joints]
    true = {"J": [j.inertia for j in joints], "K": [j.stiffness for j in joints], "B": [j.damping for j in joints],
            "k": [c.stiffness for c in pairs_named], "b": [c.damping for c in pairs_named]}
    units = {"J": "kg m^2", "K": "N m/rad", "B": "N m s/rad", "k": "N m/rad", "b": "N m s/rad"}
    a = np.eye(len(names)) if constraint_matrix is None else np.asarray(constraint_matrix, dtype=float)

    def separable(joint: str) -> bool:
        # A joint's own J, K, B are identifiable only if it alone moves its independent coordinate:
        # q_dip = 0.7 q_pip makes pip's and dip's values enter A^T X A only in combination.
        nonzero = np.flatnonzero(a[names.index(joint)])
        return len(nonzero) == 1 and np.count_nonzero(a[:, nonzero[0]]) == 1

    def support(c) -> frozenset:
        d = a.T @ (np.eye(len(names))[names.index(c.joint_j)] - np.eye(len(names))[names.index(c.joint_i)])
        return frozenset(np.flatnonzero(np.abs(d) > 1e-12).tolist())

    supports = [support(c) for c in pairs_named]

    def coupling_separable(c) -> bool:
        # k_ij, b_ij are identifiable from the off-diagonal entry they alone fill: their reduced
        # direction must touch two coordinates, and no other coupling the same two.
        own = support(c)
        return len(own) == 2 and supports.count(own) == 1

    rows = []
    for key in ("J", "K", "B", "k", "b"):
        values = list(identified.get(key, []))
        if len(values) != len(true[key]):
            raise ValueError(f"identified {key} has {len(values)} values, the model has {len(true[key])}")
        elements = names if key in ("J", "K", "B") else [c.name for c in pairs_named]
        for element, t, v in zip(elements, true[key], values, strict=True):
            dependent = key in ("J", "K", "B") and not separable(element)
            if key in ("k", "b"):
                c = pairs_named[elements.index(element)]
                dependent = not coupling_separable(c)
            rows.append({"parameter": key, "element": element, "unit": units[key], "true": t, "identified": float(v),
                         "error_pct": percent_error(float(v), t), "dependent": dependent})
    pairs = [(names.index(c.joint_i), names.index(c.joint_j)) for c in pairs_named]
    incidence = incidence_matrix(tuple(pairs), len(names))  # the physical model's own K, D assembly
    reduced = {}
    for label, diag, weights in (("M", "J", None), ("K", "K", "k"), ("D", "B", "b")):
        mats = []
        for source in (true, identified):
            w = np.asarray(source[weights], dtype=float) if weights else np.zeros(len(pairs))
            matrix = coupled_matrix(torch.as_tensor(source[diag], dtype=torch.float64),
                                    torch.as_tensor(w, dtype=torch.float64), incidence).numpy()
            mats.append(a.T @ matrix @ a)
        reduced[label] = float(100 * np.linalg.norm(mats[1] - mats[0]) / np.linalg.norm(mats[0]))
    return {"parameters": rows, "reduced": reduced}
