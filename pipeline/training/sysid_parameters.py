"""What a prior MJCF's fit fits (``training.sysid``): each parameter with its bounds and start, read from the prior,
what is held at the prior and why, and the declared extras checked against the prior's structure.

A joint that follows another through an equality, and a coupling within such a pair, are held at the prior: they
act through one combination with the leader's parameters, which absorb it. A term the prior lacks and nobody
declared is held at zero. An ``MjSpec`` joint's and tendon's stiffness and damping are 3-vectors (the first entry
is written), a tendon's springlength a 2-vector (lo, hi).
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from pipeline.records.run import HeldParameter
from pipeline.sim import constraints
from pipeline.sim.models import actuator_names, joint_names, tendon_names
from pipeline.training.sysid_config import EXTRAS, SysidConfig

# A parameter started on a bound can stall Gauss-Newton's projected step: it starts this fraction of its
# range off it.
OFF_BOUND = 1e-2
# A declared slack's band starts this fraction of each edge's range in from the extreme lengths seen, so that
# the spring acts over the outer part of the data from the first iteration: a band over every length seen adds
# no force and gives its edges and stiffness no gradient, and one wider than the truth sees an edge only where
# both springs act (a fit from there can carry the edge out of the data, where nothing pulls it back).
SLACK_START = 0.5


@dataclasses.dataclass(frozen=True)
class ParameterSpec:
    name: str
    element: str
    of: str
    attribute: str
    entry: int | None  # the entry of an MjSpec vector (stiffness, damping: 3; gear: 6; springlength: 2); None: scalar
    prior: float
    lo: float
    hi: float
    start: float


def _read(spec: mujoco.MjSpec, element: str, of: str, attribute: str, entry: int | None) -> float:
    value = getattr(getattr(spec, element)(of), attribute)
    return float(value if entry is None else value[entry])


def write_value(spec: mujoco.MjSpec, p: ParameterSpec, value: float) -> None:
    obj = getattr(spec, p.element)(p.of)
    if p.entry is None:
        setattr(obj, p.attribute, float(value))
    else:
        entries = list(getattr(obj, p.attribute))
        entries[p.entry] = float(value)
        setattr(obj, p.attribute, entries)


def _spec(name: str, element: str, of: str, attribute: str, entry: int | None, prior: float, lo: float, hi: float,
          start: float | None = None) -> ParameterSpec:
    """A fitted parameter started at ``start`` (the prior's value by default), moved ``OFF_BOUND`` of its range
    inside where it would start on a bound (or beyond it)."""
    x, off = prior if start is None else start, OFF_BOUND * (hi - lo)
    x = lo + off if x <= lo else hi - off if x >= hi else x
    return ParameterSpec(name, element, of, attribute, entry, prior, lo, hi, x)


def _within_equalities(mj: mujoco.MjModel) -> tuple[set[int], set[int]]:
    """(joints that follow another through a linear equality q_f = c0 + c1 q_l, tendons between such a pair):
    their parameters act on the leader's coordinate only, through one combination with the leader's own
    (K_l + c1^2 K_f + (1 - c1)^2 k_fl for the stiffness, likewise the rest)."""
    red = constraints.reduction(mj)
    # Linear equalities only: under a nonlinear c(q_l) a follower's spring has a shape of its own in q_l.
    linear = [(follower, leader) for follower, leader, c in red.dependent if leader >= 0 and not np.any(c[2:])]
    tendons = set()
    for t in range(mj.ntendon):
        if not _fixed(mj, t):
            continue
        wraps = range(int(mj.tendon_adr[t]), int(mj.tendon_adr[t] + mj.tendon_num[t]))
        joints = {int(mj.wrap_objid[w]) for w in wraps}
        if any(follower in joints and joints <= {follower, leader} for follower, leader in linear):
            tendons.add(t)
    return {follower for follower, _ in linear}, tendons


def _fixed(mj: mujoco.MjModel, t: int) -> bool:
    """Whether tendon ``t`` is a fixed tendon (a linear combination of joint angles), not a spatial one."""
    wraps = range(int(mj.tendon_adr[t]), int(mj.tendon_adr[t] + mj.tendon_num[t]))
    return all(int(mj.wrap_type[w]) == int(mujoco.mjtWrap.mjWRAP_JOINT) for w in wraps)


def _takes_slack(mj: mujoco.MjModel, t: int) -> str | None:
    """Why tendon ``t`` cannot take a declared slack, or None."""
    if _fixed(mj, t):
        return "is a fixed tendon (a coupling of joint angles): slack is a spatial tendon's"
    lo, hi = mj.tendon_lengthspring[t]
    if mj.tendon_stiffness[t] > 0 or lo < hi:
        return (f"already has a spring or a deadband in the prior (stiffness {mj.tendon_stiffness[t]:g} N/m, "
                f"springlength {lo:g} {hi:g}): slack is declared where the prior has neither")
    return None


def _takes_friction(mj: mujoco.MjModel, j: int, followers: set[int]) -> str | None:
    if j in followers:
        return "follows another joint through an equality: its friction acts through its leader's, declare it there"
    if mj.dof_frictionloss[mj.jnt_dofadr[j]] > 0:
        return (f"already has dry friction in the prior (frictionloss {mj.dof_frictionloss[mj.jnt_dofadr[j]]:g} "
                f"N m), which is fitted undeclared")
    return None


def _takes_transmission(mj: mujoco.MjModel, a: int) -> str | None:
    return "has a gear of zero in the prior: there is no transmission to scale" if mj.actuator_gear[a, 0] == 0 else None


def check_extras(mj: mujoco.MjModel, cfg: SysidConfig) -> None:
    """Refuses, in one line, a declared extra that does not fit the prior's structure.

    Raises:
        ValueError: a name that is no tendon, joint or actuator of the prior (the valid names listed), slack on a
            fixed tendon or on one with a spring, friction at a joint that has it or follows another, a
            transmission whose gear is zero.
    """
    followers, _ = _within_equalities(mj)
    checks = {"slack": (tendon_names(mj), lambda t: _takes_slack(mj, t)),
              "friction": (joint_names(mj), lambda j: _takes_friction(mj, j, followers)),
              "transmission": (actuator_names(mj), lambda a: _takes_transmission(mj, a))}
    for extra, (names, why_not) in checks.items():
        valid = [n for k, n in enumerate(names) if why_not(k) is None]
        for name in getattr(cfg, extra):
            if name not in names:
                raise ValueError(f"{extra}: {name!r} is no {EXTRAS[extra]} of the prior; expected among "
                                 f"{', '.join(valid) or 'none'}")
            reason = why_not(names.index(name))
            if reason is not None:
                raise ValueError(f"{extra}: {name} {reason}")


def tendon_lengths(mj: mujoco.MjModel, q: np.ndarray) -> np.ndarray:
    """(..., ntendon) every tendon's length (m) at the joint angles ``q`` (..., nq), projected onto the model's
    equalities, as MuJoCo computes it (``ten_length``)."""
    qpos = np.asarray(q, dtype=float).reshape(-1, mj.nq)
    qpos, _ = constraints.project(mj, constraints.reduction(mj), qpos, np.zeros((len(qpos), mj.nv)))
    d, out = mujoco.MjData(mj), np.empty((len(qpos), mj.ntendon))
    for k, x in enumerate(qpos):
        d.qpos[:] = x
        mujoco.mj_fwdPosition(mj, d)
        out[k] = d.ten_length
    return out.reshape(*np.shape(q)[:-1], mj.ntendon)


def _slack(mj: mujoco.MjModel, name: str, lengths: np.ndarray, cfg: SysidConfig) -> list[ParameterSpec]:
    """A declared slack: its band's edges within the lengths the tendon takes in the fitted data, lo below their
    middle and hi above it (so lo <= hi by their bounds alone), started ``SLACK_START`` in from the extremes;
    its stiffness from ``slack_stiffness`` within ``bound_factor`` of it."""
    t = tendon_names(mj).index(name)
    short, long = float(lengths[..., t].min()), float(lengths[..., t].max())
    if not long > short:
        raise ValueError(f"slack: {name}'s length does not change over the fitted data ({short:g} m): no band "
                         f"can be fitted")
    mid, (lo0, hi0), k, f = (short + long) / 2, mj.tendon_lengthspring[t], cfg.slack_stiffness, cfg.bound_factor
    return [_spec(f"{name}.springlength_lo", "tendon", name, "springlength", 0, float(lo0), short, mid,
                  short + SLACK_START * (mid - short)),
            _spec(f"{name}.springlength_hi", "tendon", name, "springlength", 1, float(hi0), mid, long,
                  long - SLACK_START * (long - mid)),
            _spec(f"{name}.stiffness", "tendon", name, "stiffness", 0, 0.0, k / f, k * f, k)]


def fitted(spec: mujoco.MjSpec, cfg: SysidConfig, q: np.ndarray | None = None, *, mj: mujoco.MjModel | None = None
           ) -> tuple[list[ParameterSpec], list[HeldParameter]]:
    """What is fitted and within which bounds, read from the prior, and what is held at the prior.

    Held: a joint that follows another through an equality, and a coupling tendon within such a pair
    (their leader's parameters absorb the combination that the motion determines); a term the prior
    lacks that is not declared.

    Args:
        q: (..., nq) the fitted data's joint angles, which a declared slack's band is bounded by.
        mj: ``spec`` compiled (compiled here when not given).

    Raises:
        ValueError: an extra that does not fit the prior (``check_extras``), or slack declared without ``q``.
    """
    mj = spec.compile() if mj is None else mj
    check_extras(mj, cfg)
    if cfg.slack and q is None:
        raise ValueError("slack is bounded by the fitted data's tendon lengths: give the joint angles q")
    followers, within = _within_equalities(mj)
    out, held = [], []
    for part in (_joint_parameters(spec, mj, cfg, followers), _tendon_parameters(spec, mj, cfg, q, within),
                 _actuator_parameters(spec, cfg)):
        out += part[0]
        held += part[1]
    return out, held


Parameters = tuple[list[ParameterSpec], list[HeldParameter]]  # what is fitted, and what is held


def _joint_parameters(spec: mujoco.MjSpec, mj: mujoco.MjModel, cfg: SysidConfig, followers: set[int]) -> Parameters:
    """Each joint's stiffness, damping, armature and dry friction (a follower's all held)."""
    out, held = [], []
    f = cfg.bound_factor
    attributes = (("stiffness", 0), ("damping", 0), ("armature", None), ("frictionloss", None))
    for jid, j in enumerate(joint_names(mj)):
        if jid in followers:
            held += [HeldParameter(f"{j}.{a}", _read(spec, "joint", j, a, e),
                                   "follows another joint through an equality: its leader's value absorbs it")
                     for a, e in attributes]
            continue
        stiffness = float(spec.joint(j).stiffness[0])
        for attribute, entry in attributes[:3]:
            prior = _read(spec, "joint", j, attribute, entry)
            if prior <= 0:  # a term the prior does not have: fitted as a scale of it, there is nothing to scale
                held.append(HeldParameter(f"{j}.{attribute}", prior, "zero in the prior"))
                continue
            out.append(_spec(f"{j}.{attribute}", "joint", j, attribute, entry, prior, prior / f, prior * f))
        prior = float(spec.joint(j).frictionloss)
        if j in cfg.friction:  # declared: within [0, the stated maximum], from the stated start
            out.append(_spec(f"{j}.frictionloss", "joint", j, "frictionloss", None, prior, 0.0, cfg.friction_max,
                             cfg.friction_start))
        elif prior > 0:  # the prior's own, up to a tenth of the spring's torque per rad and down to none
            out.append(_spec(f"{j}.frictionloss", "joint", j, "frictionloss", None, prior, 0.0,
                             max(0.1 * stiffness, 10 * prior, 1e-3)))
        else:
            held.append(HeldParameter(f"{j}.frictionloss", prior, "zero in the prior and not declared (friction)"))
    return out, held


def _tendon_parameters(spec: mujoco.MjSpec, mj: mujoco.MjModel, cfg: SysidConfig, q: np.ndarray | None,
                       within: set[int]) -> Parameters:
    """Each tendon's declared slack, and the stiffness and damping of those that have them (held within an
    equality's pair)."""
    out, held = [], []
    f = cfg.bound_factor
    lengths = tendon_lengths(mj, q) if cfg.slack else None
    for tendon in spec.tendons:
        tid = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_TENDON, tendon.name)  # the compiled model's, not the spec's
        if tendon.name in cfg.slack:
            out += _slack(mj, tendon.name, lengths, cfg)
        if mj.tendon_stiffness[tid] > 0 or mj.tendon_damping[tid] > 0:
            for attribute in ("stiffness", "damping"):
                if attribute == "stiffness" and tendon.name in cfg.slack:
                    continue
                prior = float(getattr(tendon, attribute)[0])
                if prior <= 0:
                    held.append(HeldParameter(f"{tendon.name}.{attribute}", prior, "zero in the prior"))
                    continue
                if tid in within:
                    held.append(HeldParameter(f"{tendon.name}.{attribute}", prior,
                                              "couples a joint to the one it follows: their leader's value "
                                              "absorbs it"))
                    continue
                out.append(_spec(f"{tendon.name}.{attribute}", "tendon", tendon.name, attribute, 0, prior,
                                 prior / f, prior * f))
    return out, held


def _actuator_parameters(spec: mujoco.MjSpec, cfg: SysidConfig) -> Parameters:
    """Each actuator's gear, with the gains or a declared transmission."""
    out, held = [], []
    f = cfg.bound_factor
    for actuator in spec.actuators:
        if not (cfg.gains or actuator.name in cfg.transmission):
            continue
        g = float(actuator.gear[0])
        if g == 0:
            held.append(HeldParameter(f"{actuator.name}.gear", g, "zero in the prior"))
            continue
        # A declared transmission loses tension, never adds it: an efficiency within [1 / f, 1] of the prior's gear.
        lo, hi = sorted((g / f, g if actuator.name in cfg.transmission else g * f))
        out.append(_spec(f"{actuator.name}.gear", "actuator", actuator.name, "gear", 0, g, lo, hi))
    return out, held


def sysid_parameters(specs: list[ParameterSpec], starts: np.ndarray):
    """The model's parameters, then each trajectory's initial independent positions and velocities."""
    from mujoco import sysid

    params = sysid.ParameterDict()
    for p in specs:
        param = sysid.Parameter(p.name, p.prior, p.lo, p.hi)
        param.value[:] = p.start
        params.add(param)
    for i, x in enumerate(starts):
        params.add(sysid.Parameter(f"trajectory_{i}.initial_state", x, x - 10.0, x + 10.0))
    return params

