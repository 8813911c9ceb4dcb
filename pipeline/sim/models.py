"""Loading MJCF models and reading their physical parameters back by name.

The MJCF is the single source of truth: every number here comes from the compiled
``mujoco.MjModel``, never from a copy in Python.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
from pathlib import Path

import mujoco
import numpy as np

MODELS_DIR = Path(__file__).resolve().parent / "mjcf"  # shipped in the package; models/ links here


class ModelError(ValueError):
    """A model that cannot be found, parsed or compiled (one-line message naming the file)."""


@dataclasses.dataclass(frozen=True, eq=False)
class Model:
    """A compiled MJCF model with its provenance.

    Attributes:
        name: the project's model name (``joint``, ``finger``, ``hand``) or the file's stem.
        path: the MJCF file it was loaded from.
        xml: the model's MJCF text (``MjSpec.to_xml``); ``mj`` is compiled from this text, so that
            compiling it again gives the simulated model bit for bit.
        sha256: hex digest of ``xml``.
        mj: the compiled ``mujoco.MjModel``.
    """

    name: str
    path: Path
    xml: str
    sha256: str
    mj: mujoco.MjModel


DEFAULT_MODELS = ("joint", "finger", "hand")  # simplest first: the order of tables and datasets
MOVABLE = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))  # one qpos and one dof each
_ENERGY = int(mujoco.mjtEnableBit.mjENBL_ENERGY)


def model_names() -> list[str]:
    """Names of the project's own models (the ``models/*.xml`` stems), defaults first."""
    stems = {p.stem for p in MODELS_DIR.glob("*.xml")}
    return [n for n in DEFAULT_MODELS if n in stems] + sorted(stems - set(DEFAULT_MODELS))


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def resolve(spec: str | Path) -> Path:
    """Maps a model name or an MJCF path to an existing file.

    Raises:
        ModelError: unknown name, or a path that does not exist.
    """
    spec_str = str(spec)
    if not spec_str.endswith(".xml") and "/" not in spec_str and "\\" not in spec_str:
        path = MODELS_DIR / f"{spec_str}.xml"
        if not path.is_file():
            raise ModelError(
                f"unknown model {spec_str!r}: expected one of {model_names()} or a path to an MJCF file"
            )
        return path
    path = Path(spec).expanduser()
    if not path.is_file():
        raise ModelError(f"MJCF file not found: {path}")
    return path


def load(spec: str | Path) -> Model:
    """Loads and compiles a model by name (``joint``, ``finger``, ``hand``) or MJCF path.

    Args:
        spec: a project model name or a path to any MJCF file.

    Returns:
        The compiled model with its MJCF text and sha256.

    Raises:
        ModelError: unknown name, missing file, malformed XML or a model that does not compile,
            with a one-line message naming the file.
    """
    path = resolve(spec)
    try:
        spec_obj = mujoco.MjSpec.from_file(str(path))
        # The stored MJCF is the model as simulated: with energies on (with_energy's flag, which
        # changes no dynamics), so that whoever recompiles a dataset's model_xml gets them too.
        spec_obj.option.enableflags |= _ENERGY
        xml, mj = _text_and_model(spec_obj)
    except ValueError as err:
        raise ModelError(f"cannot load MJCF {path}: {_one_line(err)}") from None
    if mj.njnt == 0:
        raise ModelError(f"MJCF {path} has no joints: nothing to simulate or learn")
    mj = with_energy(mj)
    name = path.stem
    return Model(name=name, path=path, xml=xml, sha256=hashlib.sha256(xml.encode()).hexdigest(), mj=mj)


def _text_and_model(spec: mujoco.MjSpec) -> tuple[str, mujoco.MjModel]:
    """The spec's MJCF text and the model compiled from that text.

    ``to_xml`` writes values the compiler derived (a tendon's spring length, a capsule's frame from
    its ``fromto``) to six significant digits, so the text compiles to a model a few 1e-7 away from
    the spec's: the text is what a dataset stores, so the text is what is simulated. A model whose
    text does not compile alone (mesh files named relative to its folder) keeps the spec's compile.
    """
    compiled = spec.compile()
    xml = spec.to_xml()
    try:
        return xml, mujoco.MjModel.from_xml_string(xml)
    except ValueError:
        return xml, compiled


def conservative(model: Model) -> Model:
    """The model with every dissipative element removed: a system whose energy is conserved.

    Joint and tendon damping and dry friction (``frictionloss``) are zeroed, and equalities and joint
    limits are switched off (all three are soft constraints, which dissipate). Springs, inertia,
    gravity and actuators stay. The variant's own MJCF text and hash come with it, so datasets made
    from it are as self-describing as any.
    """
    spec = mujoco.MjSpec.from_string(model.xml)
    for joint in spec.joints:
        joint.damping = [0.0, 0.0, 0.0]  # polynomial coefficients
        joint.frictionloss = 0.0
        joint.limited = mujoco.mjtLimited.mjLIMITED_FALSE
    for tendon in spec.tendons:
        tendon.damping = [0.0, 0.0, 0.0]
        tendon.frictionloss = 0.0
    for equality in spec.equalities:
        equality.active = False
    xml, mj = _text_and_model(spec)
    mj = with_energy(mj)
    return Model(name=f"{model.name}_conservative", path=model.path, xml=xml,
                 sha256=hashlib.sha256(xml.encode()).hexdigest(), mj=mj)


def with_energy(mj: mujoco.MjModel) -> mujoco.MjModel:
    """``mj`` itself when it computes energies, else a copy that does (the caller's model is never changed).

    Energies are part of every recorded sample and of the evaluation; models this project did not
    write may not enable them, and the flag changes no dynamics. This and ``load`` (on the MJCF it
    stores) are the only places that set it.
    """
    if mj.opt.enableflags & _ENERGY:
        return mj
    enabled = copy.deepcopy(mj)
    enabled.opt.enableflags |= _ENERGY
    return enabled


def from_xml(xml: str, *, integrator: mujoco.mjtIntegrator | None = None) -> mujoco.MjModel:
    """Compiles MJCF text (a dataset's ``model_xml``) with energies enabled and, optionally, another integrator."""
    mj = with_energy(mujoco.MjModel.from_xml_string(xml))
    if integrator is not None:
        mj.opt.integrator = int(integrator)
    return mj


def movable_joints(mj: mujoco.MjModel) -> np.ndarray:
    """Ids of the hinge and slide joints, in joint order: the joints this project simulates and learns."""
    return np.array([j for j in range(mj.njnt) if int(mj.jnt_type[j]) in MOVABLE], dtype=int)


def check_supported(mj: mujoco.MjModel, name: str) -> None:
    """Refuses joints this project cannot learn: free and ball joints move in quaternion
    coordinates (nq != nv), which its data, learners and replay do not handle.

    Raises:
        ModelError: naming the first such joint.
    """
    for j in range(mj.njnt):
        kind = int(mj.jnt_type[j])
        if kind not in MOVABLE:
            label = "free" if kind == int(mujoco.mjtJoint.mjJNT_FREE) else "ball"
            joint = mujoco.mj_id2name(mj, mujoco.mjtObj.mjOBJ_JOINT, j) or f"#{j}"
            raise ModelError(f"model {name!r} has a {label} joint {joint!r}: only hinge and slide joints are "
                             f"supported (quaternion coordinates are not)")


def names(mj: mujoco.MjModel, obj: mujoco.mjtObj, count: int) -> list[str]:
    """Names of ``count`` objects of one type, in index order (empty string when unnamed)."""
    return [mujoco.mj_id2name(mj, obj, i) or "" for i in range(count)]


def joint_names(mj: mujoco.MjModel) -> list[str]:
    return names(mj, mujoco.mjtObj.mjOBJ_JOINT, mj.njnt)


def actuator_names(mj: mujoco.MjModel) -> list[str]:
    return names(mj, mujoco.mjtObj.mjOBJ_ACTUATOR, mj.nu)


def tendon_names(mj: mujoco.MjModel) -> list[str]:
    return names(mj, mujoco.mjtObj.mjOBJ_TENDON, mj.ntendon)


@dataclasses.dataclass(frozen=True)
class JointParameters:
    """One joint's spring-mass-damper parameters (paper eq. 2), read from the compiled model.

    ``inertia`` is the diagonal of MuJoCo's mass matrix at ``qpos0`` (armature plus link inertia);
    ``armature`` is the reflected inertia alone.
    """

    name: str
    armature: float  # kg m^2
    inertia: float  # kg m^2, M_ii(qpos0)
    stiffness: float  # N m/rad
    damping: float  # N m s/rad
    range: tuple[float, float] | None  # rad, None when unlimited


@dataclasses.dataclass(frozen=True)
class Coupling:
    """A fixed tendon L = q_j - q_i with a spring and damper: tau_i = k (q_j - q_i) + b (q_j' - q_i')."""

    name: str
    joint_i: str
    joint_j: str
    stiffness: float  # N m/rad
    damping: float  # N m s/rad


@dataclasses.dataclass(frozen=True)
class EqualityCoupling:
    """A joint equality q_1 = c0 + c1 q_2 + c2 q_2^2 + ... (``polycoef``)."""

    name: str
    joint1: str
    joint2: str
    polycoef: tuple[float, ...]


def joint_parameters(mj: mujoco.MjModel) -> list[JointParameters]:
    """Per-joint J, B, K of every hinge or slide joint, in joint order."""
    data = mujoco.MjData(mj)
    mujoco.mj_forward(mj, data)
    mass = np.zeros((mj.nv, mj.nv))
    mujoco.mj_fullM(mj, data, mass)
    out = []
    jnames = joint_names(mj)
    for j in movable_joints(mj):
        name, dof = jnames[j], mj.jnt_dofadr[j]
        limited = bool(mj.jnt_limited[j])
        out.append(
            JointParameters(
                name=name,
                armature=float(mj.dof_armature[dof]),
                inertia=float(mass[dof, dof]),
                stiffness=float(mj.jnt_stiffness[j]),
                damping=float(mj.dof_damping[dof]),
                range=(float(mj.jnt_range[j, 0]), float(mj.jnt_range[j, 1])) if limited else None,
            )
        )
    return out


def couplings(mj: mujoco.MjModel) -> list[Coupling]:
    """Fixed tendons that couple two joints as in eq. 4 (coefficients -1 on i, +1 on j)."""
    out = []
    tnames, jnames = tendon_names(mj), joint_names(mj)
    for t in range(mj.ntendon):
        adr, num = mj.tendon_adr[t], mj.tendon_num[t]
        types = mj.wrap_type[adr : adr + num]
        if num != 2 or any(int(w) != int(mujoco.mjtWrap.mjWRAP_JOINT) for w in types):
            continue
        coefs = mj.wrap_prm[adr : adr + num]
        if sorted(coefs.tolist()) != [-1.0, 1.0]:
            continue
        i, j = (adr, adr + 1) if coefs[0] < 0 else (adr + 1, adr)
        out.append(
            Coupling(
                name=tnames[t],
                joint_i=jnames[mj.wrap_objid[i]],
                joint_j=jnames[mj.wrap_objid[j]],
                stiffness=float(mj.tendon_stiffness[t]),
                damping=float(mj.tendon_damping[t]),
            )
        )
    return out


def equality_couplings(mj: mujoco.MjModel) -> list[EqualityCoupling]:
    """Active joint equalities (``<equality><joint .../>``)."""
    out = []
    eq_names, jnames = names(mj, mujoco.mjtObj.mjOBJ_EQUALITY, mj.neq), joint_names(mj)
    for e in range(mj.neq):
        if int(mj.eq_type[e]) != int(mujoco.mjtEq.mjEQ_JOINT):
            continue
        out.append(
            EqualityCoupling(
                name=eq_names[e],
                joint1=jnames[mj.eq_obj1id[e]],
                joint2=jnames[mj.eq_obj2id[e]] if mj.eq_obj2id[e] >= 0 else "",
                polycoef=tuple(float(c) for c in mj.eq_data[e, :5]),
            )
        )
    return out
