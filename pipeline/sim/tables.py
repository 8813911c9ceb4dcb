"""Markdown tables of a model's physical parameters, generated from the compiled MJCF."""

from __future__ import annotations

from pipeline.sim.models import Model, couplings, equality_couplings, joint_parameters


def _g(x: float) -> str:
    return f"{x:.4g}"


def parameter_tables(model: Model) -> str:
    """Joint, coupling and equality tables of one model as markdown (for the README)."""
    mj = model.mj
    lines = [
        f"**{model.name}** ({mj.njnt} joints, {mj.ntendon} tendons, {mj.nu} actuators, "
        f"{mj.neq} equalities; timestep {mj.opt.timestep:g} s)",
        "",
        "| joint | J: armature (kg m^2) | M_ii(q0) (kg m^2) | K (N m/rad) | B (N m s/rad) | range (rad) |",
        "|---|---|---|---|---|---|",
    ]
    for p in joint_parameters(mj):
        rng = "unlimited" if p.range is None else f"[{p.range[0]:.3g}, {p.range[1]:.3g}]"
        lines.append(
            f"| {p.name} | {_g(p.armature)} | {_g(p.inertia)} | {_g(p.stiffness)} | {_g(p.damping)} | {rng} |"
        )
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
