"""Markdown tables of a model's physical parameters, generated from the compiled MJCF."""

from __future__ import annotations

import mujoco
import numpy as np

from pipeline.sim.models import Model, actuator_names, couplings, equality_couplings, joint_parameters


def _g(x: float) -> str:
    return f"{x:.4g}"


def parameter_tables(model: Model) -> str:
    """Joint, coupling and equality tables of one model as markdown (for the README)."""
    mj = model.mj
    friction = bool(np.any(mj.dof_frictionloss > 0))  # a column only where some joint has dry friction
    lines = [
        f"**{model.name}** ({mj.njnt} joints, {mj.ntendon} tendons, {mj.nu} actuators, "
        f"{mj.neq} equalities; timestep {mj.opt.timestep:g} s)",
        "",
        "| joint | J: armature (kg m^2) | M_ii(q0) (kg m^2) | K (N m/rad) | B (N m s/rad) | "
        + ("F: dry friction (N m) | " if friction else "") + "range (rad) |",
        "|---|---|---|---|---|" + ("---|" if friction else "") + "---|",
    ]
    for j, p in enumerate(joint_parameters(mj)):
        rng = "unlimited" if p.range is None else f"[{p.range[0]:.3g}, {p.range[1]:.3g}]"
        dry = f" {_g(mj.dof_frictionloss[mj.jnt_dofadr[j]])} |" if friction else ""
        lines.append(
            f"| {p.name} | {_g(p.armature)} | {_g(p.inertia)} | {_g(p.stiffness)} | {_g(p.damping)} |{dry} {rng} |"
        )
    lines += _slack(mj) + _transmission(mj)
    cps = couplings(mj)
    if cps:
        lines += ["", "| coupling tendon | joint i | joint j | k_ij (N m/rad) | b_ij (N m s/rad) |",
                  "|---|---|---|---|---|"]
        lines += [f"| {c.name} | {c.joint_i} | {c.joint_j} | {_g(c.stiffness)} | {_g(c.damping)} |" for c in cps]
    eqs = equality_couplings(mj)
    if eqs:
        lines += ["", "| equality | joint q_1 | follows q_2 | q_1 = c0 + c1 q_2 + ... |", "|---|---|---|---|"]
        for e in eqs:
            terms = [f"{c:g}" if k == 0 else f"{c:g} q_2" if k == 1 else f"{c:g} q_2^{k}"
                     for k, c in enumerate(e.polycoef) if c]
            poly = " + ".join(terms) or "0"
            lines.append(f"| {e.name} | {e.joint1} | {e.joint2} | {poly} |")
    return "\n".join(lines) + "\n"


def _slack(mj: mujoco.MjModel) -> list[str]:
    """Spatial tendons with a spring deadband (slack): no force within the band, a spring beyond it."""
    rows = []
    for t in range(mj.ntendon):
        lo, hi = mj.tendon_lengthspring[t]
        if mj.tendon_stiffness[t] > 0 and lo < hi:
            name = mujoco.mj_id2name(mj, mujoco.mjtObj.mjOBJ_TENDON, t)
            rows.append(f"| {name} | [{lo:.4g}, {hi:.4g}] | {_g(mj.tendon_stiffness[t])} |")
    header = ["", "| slack tendon | no force within (m) | stiffness beyond (N/m) |", "|---|---|---|"]
    return header + rows if rows else []


def _transmission(mj: mujoco.MjModel) -> list[str]:
    """Actuators whose gear is not of unit size: the share of the commanded force that the tendon carries."""
    gears = np.abs(mj.actuator_gear[:, 0])
    if np.all(gears == 1):
        return []
    rows = [f"| {name} | {_g(g)} |" for name, g in zip(actuator_names(mj), gears, strict=True)]
    return ["", "| actuator | transmission (force carried per unit commanded) |", "|---|---|", *rows]
