"""Rerun recordings of MuJoCo ground truth against learned models' predicted joint positions.

Every learned model's predicted q is pushed through MuJoCo's own forward kinematics
(``pipeline.replay.scene``), so the viewer shows exactly the bodies and tendon paths MuJoCo would draw
for that q. One recording holds, on the ``sim_time`` timeline (seconds, a duration):

    /truth/bodies/<body>                     Transform3D: the body's world pose (d.xpos, d.xquat)
    /truth/bodies/<body>/geoms/<geom>        static: the geom's pose in its body and its shape
    /truth/tendons/<tendon>                  LineStrips3D: the spatial tendon's path (world)
    /<model>/...                             the same for each learned model, in its own colour
    /<model>/ghost/...                       the ground truth again, faint, inside the model's view
    /plots/joints/<joint>                    Scalars: truth and every model (rad, or m for slides)
    /plots/energy/{potential,kinetic,total}  Scalars: truth and every model (J)
    /plots/error                             Scalars: RMS over qpos of q_pred - q_true per model

``/<model>`` (and ``/truth``) carry a static x offset so that the copies stand side by side in a
plain 3D view; the default blueprint gives each its own 3D view (origin ``/<model>``, where the
offset does not apply) in a row above the plots. Open the file with ``rerun file.rrd``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import shutil
import sys
import uuid
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from pipeline.files import atomic_path
from pipeline.replay.scene import (
    Kinematics,
    default_spacing,
    forward_kinematics,
    geom_rgba,
    hold_last_finite,
    model_reach,
    qpos_branches,
    qpos_labels,
    rms_error,
    visible_geoms,
)
from pipeline.sim.mechanics import Energies, Mechanics

TIMELINE = "sim_time"
TRUTH = "truth"  # the ground truth's entity root; no learned model may take this name
PLOTS = "plots"
RESERVED_NAMES = frozenset({TRUTH, PLOTS})
ENERGY_TERMS = ("potential", "kinetic", "total")
DEFAULT_PORT = 9876  # the Rerun viewer's default gRPC port
FLUSH_TIMEOUT_S = 120.0  # a viewer that never answers must not hang the caller forever

# tab10 without its grey: distinct on the viewer's dark background and far from the skin-coloured
# ground truth. The same colour marks a model in 3D and in every plot.
PALETTE = np.array(
    [
        [31, 119, 180],
        [255, 127, 14],
        [44, 160, 44],
        [214, 39, 40],
        [148, 103, 189],
        [140, 86, 75],
        [227, 119, 194],
        [188, 189, 34],
        [23, 190, 207],
    ],
    dtype=np.uint8,
)
TRUTH_PLOT_RGB = np.array([220, 220, 220], dtype=np.uint8)  # light grey: readable on a dark plot
GHOST_ALPHA = 0.25


# ----------------------------------------------------------------------------- validation


def _shape(value: np.ndarray) -> str:
    return str(tuple(np.shape(value)))


def _as_float(name: str, value: object) -> np.ndarray:
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"expected {name} to be a numeric array, got {type(value).__name__}") from None


def _validated(
    mj: mujoco.MjModel,
    time: object,
    truth_qpos: object,
    predictions: Mapping[str, object],
    truth_qvel: object | None,
    predicted_qvel: Mapping[str, object] | None,
) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray], np.ndarray | None, dict[str, np.ndarray]]:
    """Checks every input once, with one-line messages; returns float64 arrays."""
    t = _as_float("time", time)
    if t.ndim != 1 or len(t) < 1:
        raise ValueError(f"expected time of shape (T,) with T >= 1, got {_shape(t)}")
    if not np.all(np.isfinite(t)):
        raise ValueError("expected finite time values (s), got NaN or inf")
    if np.any(np.diff(t) <= 0):
        raise ValueError("expected strictly increasing time values (s): one recorded step per time")
    steps = len(t)
    q = _as_float("truth_qpos", truth_qpos)
    if q.shape != (steps, mj.nq):
        raise ValueError(f"expected truth_qpos of shape (T={steps}, nq={mj.nq}), got {_shape(q)}")
    if not np.all(np.isfinite(q)):
        raise ValueError("expected finite truth_qpos, got NaN or inf")
    if not isinstance(predictions, Mapping):
        raise ValueError(f"expected predictions as a mapping {{model name: (T, nq) array}}, got {type(predictions)}")
    preds: dict[str, np.ndarray] = {}
    seen: dict[str, str] = {}
    for name, value in predictions.items():
        if not isinstance(name, str) or not name.strip():
            raise ValueError(f"expected non-empty string model names, got {name!r}")
        if name in RESERVED_NAMES:
            raise ValueError(f"model name {name!r} is reserved: choose another than {sorted(RESERVED_NAMES)}")
        part = rr.escape_entity_path_part(name)
        if part in seen:
            raise ValueError(f"model names {seen[part]!r} and {name!r} map to the same entity path")
        seen[part] = name
        p = _as_float(f"predictions[{name!r}]", value)
        # Non-finite predictions are allowed: a diverged rollout is a result worth showing.
        if p.shape != (steps, mj.nq):
            raise ValueError(f"expected predictions[{name!r}] of shape (T={steps}, nq={mj.nq}), got {_shape(p)}")
        preds[name] = p
    v = None
    if truth_qvel is not None:
        v = _as_float("truth_qvel", truth_qvel)
        if v.shape != (steps, mj.nv):
            raise ValueError(f"expected truth_qvel of shape (T={steps}, nv={mj.nv}), got {_shape(v)}")
    pred_v: dict[str, np.ndarray] = {}
    for name, value in (predicted_qvel or {}).items():
        if name not in preds:
            raise ValueError(f"predicted_qvel has model {name!r} that predictions lacks: {sorted(preds)}")
        pv = _as_float(f"predicted_qvel[{name!r}]", value)
        if pv.shape != (steps, mj.nv):
            raise ValueError(f"expected predicted_qvel[{name!r}] of shape (T={steps}, nv={mj.nv}), got {_shape(pv)}")
        pred_v[name] = pv
    return t, q, preds, v, pred_v


# ----------------------------------------------------------------------------- geometry


def _rgba8(rgba: np.ndarray) -> np.ndarray:
    return np.clip(np.round(np.asarray(rgba, dtype=np.float64) * 255), 0, 255).astype(np.uint8)


def _xyzw(wxyz: np.ndarray) -> np.ndarray:
    """MuJoCo's w-x-y-z quaternions (..., 4) in Rerun's x-y-z-w order."""
    return np.asarray(wxyz)[..., [1, 2, 3, 0]]


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals (V, 3): without them the viewer cannot shade a mesh."""
    v0, v1, v2 = (vertices[faces[:, i]] for i in range(3))
    face_normals = np.cross(v1 - v0, v2 - v0)
    normals = np.zeros_like(vertices)
    for i in range(3):
        np.add.at(normals, faces[:, i], face_normals)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return normals / np.where(length > 0, length, 1.0)


def geom_shape(mj: mujoco.MjModel, g: int, rgba: np.ndarray, fill: rr.components.FillMode) -> rr.AsComponents | None:
    """The Rerun archetype drawing geom ``g`` in its own frame, or None for types not drawn.

    MuJoCo centres capsules and cylinders on the geom frame, size = [radius, half_length] along
    local z; Rerun's capsules start at their translation and run along +z. Height fields and
    SDFs are not drawn.

    Args:
        mj: the compiled model.
        g: geom id.
        rgba: (4,) colour, 0-1.
        fill: how the solids are drawn (meshes are always solid).
    """
    kind = int(mj.geom_type[g])
    size = np.asarray(mj.geom_size[g], dtype=np.float64)
    colors = [_rgba8(rgba)]
    geom = mujoco.mjtGeom
    if kind == int(geom.mjGEOM_CAPSULE):
        return rr.Capsules3D(
            lengths=[2 * size[1]], radii=[size[0]], translations=[[0.0, 0.0, -size[1]]], colors=colors, fill_mode=fill
        )
    if kind == int(geom.mjGEOM_CYLINDER):
        return rr.Cylinders3D(lengths=[2 * size[1]], radii=[size[0]], colors=colors, fill_mode=fill)
    if kind == int(geom.mjGEOM_SPHERE):
        return rr.Ellipsoids3D(half_sizes=[[size[0]] * 3], colors=colors, fill_mode=fill)
    if kind == int(geom.mjGEOM_ELLIPSOID):
        return rr.Ellipsoids3D(half_sizes=[size], colors=colors, fill_mode=fill)
    if kind == int(geom.mjGEOM_BOX):
        return rr.Boxes3D(half_sizes=[size], colors=colors, fill_mode=fill)
    if kind == int(geom.mjGEOM_PLANE):
        # A plane's size is its half extent in x and y, 0 meaning infinite: draw a finite thin slab
        # whose top face is the plane.
        half = max(10 * model_reach(mj), 1.0)
        hx, hy = (size[i] if size[i] > 0 else half for i in range(2))
        thick = 1e-3 * max(hx, hy)
        return rr.Boxes3D(half_sizes=[[hx, hy, thick]], centers=[[0.0, 0.0, -thick]], colors=colors, fill_mode=fill)
    if kind == int(geom.mjGEOM_MESH):
        mesh = int(mj.geom_dataid[g])
        vadr, vnum = int(mj.mesh_vertadr[mesh]), int(mj.mesh_vertnum[mesh])
        fadr, fnum = int(mj.mesh_faceadr[mesh]), int(mj.mesh_facenum[mesh])
        # The compiler already moved the mesh to its geom frame (vertices and geom_pos/quat agree).
        vertices = np.asarray(mj.mesh_vert[vadr : vadr + vnum], dtype=np.float64)
        faces = np.asarray(mj.mesh_face[fadr : fadr + fnum], dtype=np.int64)
        return rr.Mesh3D(
            vertex_positions=vertices,
            triangle_indices=faces.astype(np.uint32),
            vertex_normals=_vertex_normals(vertices, faces),
            albedo_factor=colors[0],
        )
    return None


def _names(mj: mujoco.MjModel, obj: mujoco.mjtObj, count: int, kind: str) -> list[str]:
    """Entity-path-safe, unique names for ``count`` objects (``<kind><id>`` when unnamed)."""
    out: list[str] = []
    taken: set[str] = set()
    for i in range(count):
        name = mujoco.mj_id2name(mj, obj, i) or f"{kind}{i}"
        if name in taken:
            name = f"{name}_{i}"
        taken.add(name)
        out.append(rr.escape_entity_path_part(name))
    return out


def body_names(mj: mujoco.MjModel) -> list[str]:
    """The entity path part of each body, in id order (``world`` is body 0)."""
    return _names(mj, mujoco.mjtObj.mjOBJ_BODY, mj.nbody, "body")


def entity_root(name: str) -> str:
    """The entity path under which one copy (``truth`` or a model's name) is logged."""
    return "/" + rr.escape_entity_path_part(name)


# ----------------------------------------------------------------------------- logging


@dataclasses.dataclass(frozen=True)
class _Look:
    """How one copy of the model is drawn."""

    body_rgba: np.ndarray | None  # (4,) 0-1 for every geom, or None for the MJCF's own colours
    tendon_rgba: np.ndarray | None  # (4,) 0-1 for every tendon, or None for the MJCF's own
    alpha: float  # multiplies every geom's alpha
    fill: rr.components.FillMode


def _truth_look() -> _Look:
    return _Look(body_rgba=None, tendon_rgba=None, alpha=1.0, fill=rr.components.FillMode.Solid)


def _ghost_look() -> _Look:
    # Rerun ignores line alpha, so the ghost's tendons are paled toward white instead.
    return _Look(
        body_rgba=None, tendon_rgba=None, alpha=GHOST_ALPHA, fill=rr.components.FillMode.TransparentFillMajorWireframe
    )


def _model_look(index: int) -> _Look:
    rgb = PALETTE[index % len(PALETTE)] / 255.0
    return _Look(
        body_rgba=np.append(rgb, 1.0),
        tendon_rgba=np.append(0.6 * rgb, 1.0),  # darker than the bones, so the paths stand out
        alpha=1.0,
        fill=rr.components.FillMode.Solid,
    )


def _log_geometry(rec: rr.RecordingStream, root: str, mj: mujoco.MjModel, look: _Look) -> None:
    """Static geometry under ``<root>/bodies/<body>/geoms/<geom>``, each in its body's frame."""
    bodies = body_names(mj)
    geoms = _names(mj, mujoco.mjtObj.mjOBJ_GEOM, mj.ngeom, "geom")
    for g in visible_geoms(mj):
        rgba = (geom_rgba(mj, g) if look.body_rgba is None else look.body_rgba).copy()
        rgba[3] = (rgba[3] if rgba[3] > 0 else 1.0) * look.alpha  # a shown collision geom may be transparent
        shape = geom_shape(mj, g, rgba, look.fill)
        if shape is None:
            continue
        pose = rr.Transform3D(translation=mj.geom_pos[g], quaternion=rr.Quaternion(xyzw=_xyzw(mj.geom_quat[g])))
        path = f"{root}/bodies/{bodies[int(mj.geom_bodyid[g])]}/geoms/{geoms[g]}"
        rec.log(path, pose, shape, static=True, strict=True)


def _time_index(time: np.ndarray) -> list[rr.TimeColumn]:
    return [rr.TimeColumn(TIMELINE, duration=time)]


def _log_bodies(rec: rr.RecordingStream, root: str, mj: mujoco.MjModel, time: np.ndarray, kin: Kinematics) -> None:
    """One Transform3D column per body: its world pose at every step."""
    for b, name in enumerate(body_names(mj)):
        columns = rr.Transform3D.columns(translation=kin.body_pos[:, b], quaternion=_xyzw(kin.body_quat[:, b]))
        rec.send_columns(f"{root}/bodies/{name}", indexes=_time_index(time), columns=columns, strict=True)


def _tendon_rgba(mj: mujoco.MjModel, tendon: int, look: _Look) -> np.ndarray:
    rgba = np.array(mj.tendon_rgba[tendon] if look.tendon_rgba is None else look.tendon_rgba, dtype=np.float64)
    if look.alpha < 1:
        rgba[:3] = 1 - look.alpha * (1 - rgba[:3])  # pale toward white: line alpha is ignored
    return rgba


def _log_tendons(
    rec: rr.RecordingStream, root: str, mj: mujoco.MjModel, time: np.ndarray, kin: Kinematics, look: _Look
) -> None:
    """The tendon paths as LineStrips3D columns; per-step strip counts may differ (partition)."""
    names = _names(mj, mujoco.mjtObj.mjOBJ_TENDON, mj.ntendon, "tendon")
    for i, tendon in kin.tendons.items():
        path = f"{root}/tendons/{names[i]}"
        rgba = _rgba8(_tendon_rgba(mj, i, look))
        rec.log(
            path,
            rr.LineStrips3D.from_fields(radii=[float(mj.tendon_width[i])], colors=[rgba]),
            static=True,
            strict=True,
        )
        if not len(tendon.strip_sizes):
            continue  # never drawn (no path points at any step)
        columns = rr.LineStrips3D.columns(strips=tendon.strips()).partition(tendon.step_strips)
        rec.send_columns(path, indexes=_time_index(time), columns=columns, strict=True)


def _plottable(values: np.ndarray) -> np.ndarray:
    """inf -> NaN: a gap in the plot, where an infinite point would wreck the axis range."""
    out = np.array(values, dtype=np.float64, copy=True)
    out[np.isinf(out)] = np.nan
    return out


def _log_series(
    rec: rr.RecordingStream, path: str, time: np.ndarray, values: np.ndarray, names: list[str], colors: np.ndarray
) -> None:
    """(T, K) values as K named series on one entity: one row of K scalars per step."""
    steps, k = values.shape
    rec.log(path, rr.SeriesLines(names=names, colors=colors), static=True, strict=True)
    columns = rr.Scalars.columns(scalars=_plottable(values).reshape(-1)).partition(np.full(steps, k))
    rec.send_columns(path, indexes=_time_index(time), columns=columns, strict=True)


def _plot_colors(count: int) -> np.ndarray:
    """Truth first, then each model in its palette colour."""
    return np.vstack([TRUTH_PLOT_RGB] + [PALETTE[i % len(PALETTE)] for i in range(count)])


def _log_plots(
    rec: rr.RecordingStream,
    mj: mujoco.MjModel,
    time: np.ndarray,
    truth_qpos: np.ndarray,
    predictions: dict[str, np.ndarray],
    energy: dict[str, Energies],
) -> None:
    """Joint angles, energies and the running error as time series under ``/plots``."""
    models = list(predictions)
    names = ["MuJoCo", *models]
    colors = _plot_colors(len(models))
    for j, label in enumerate(qpos_labels(mj)):
        values = np.column_stack([truth_qpos[:, j]] + [predictions[m][:, j] for m in models])
        _log_series(rec, f"/{PLOTS}/joints/{rr.escape_entity_path_part(label)}", time, values, names, colors)
    for term in _energy_terms(energy):
        nan = np.full(len(time), np.nan)
        columns = [e.term(term) for e in energy.values()]
        values = np.column_stack([nan if c is None else c for c in columns])
        _log_series(rec, f"/{PLOTS}/energy/{term}", time, values, names, colors)
    if models:
        error = np.column_stack([rms_error(truth_qpos, predictions[m]) for m in models])
        _log_series(rec, f"/{PLOTS}/error", time, error, models, colors[1:])


def _energy_terms(energy: dict[str, Energies]) -> list[str]:
    """The energy terms someone has: potential always, kinetic and total with velocities."""
    return [t for t in ENERGY_TERMS if any(e.term(t) is not None for e in energy.values())]


def _joint_grid(labels: Sequence[str], name: str, legend: bool) -> rrb.Grid:
    views = [rrb.TimeSeriesView(origin=f"/{PLOTS}/joints/{rr.escape_entity_path_part(label)}", name=label,
                                plot_legend=None if legend else rrb.PlotLegend(visible=False)) for label in labels]
    return rrb.Grid(*views, grid_columns=max(1, math.ceil(math.sqrt(len(views)))), name=name)


def build_blueprint(
    model_names: Sequence[str], joint_labels: Sequence[str], energy_terms: Sequence[str] = ("potential",),
    joint_groups: Sequence[str] | None = None,
) -> rrb.Blueprint:
    """The default layout: one 3D view per copy in a row above the plots.

    Args:
        model_names: the learned models, in display order (the ground truth comes first).
        joint_labels: ``qpos_labels(mj)``: one plot each.
        energy_terms: the energy plots present, a subset of ``ENERGY_TERMS``.
        joint_groups: ``qpos_branches(mj)``: with more than one branch (a hand's fingers), a tab
            of joint plots per branch instead of one grid.
    """
    views_3d = [rrb.Spatial3DView(origin=entity_root(TRUTH), name="MuJoCo (truth)")]
    views_3d += [rrb.Spatial3DView(origin=entity_root(m), name=f"{m} (ghost: truth)") for m in model_names]
    groups = list(dict.fromkeys(joint_groups or []))
    # Small plots keep no legend (it covers their lines); the error plot's names every model's colour.
    legend = len(joint_labels) <= 4
    if len(groups) > 1:
        joints = rrb.Tabs(*[_joint_grid([lab for lab, g in zip(joint_labels, joint_groups, strict=True) if g == group],
                                        group, legend) for group in groups], name="joints")
    else:
        joints = _joint_grid(joint_labels, "joints", legend)
    side: list[rrb.Container | rrb.View] = []
    if model_names:
        side.append(rrb.TimeSeriesView(origin=f"/{PLOTS}/error", name="RMS error (rad)"))
    if energy_terms:
        energy_views = [rrb.TimeSeriesView(origin=f"/{PLOTS}/energy/{t}", name=f"{t} energy (J)") for t in energy_terms]
        side.append(rrb.Tabs(*energy_views, name="energy"))
    plots = rrb.Horizontal(joints, rrb.Vertical(*side), column_shares=[3, 2]) if side else joints
    return rrb.Blueprint(
        rrb.Vertical(rrb.Horizontal(*views_3d), plots, row_shares=[3, 2]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline=TIMELINE),
    )


def _rerun_executable() -> str | None:
    """The viewer binary: on PATH, else beside this interpreter (a venv that was not activated)."""
    found = shutil.which("rerun")
    if found:
        return found
    beside = Path(sys.executable).with_name("rerun")
    return str(beside) if beside.is_file() else None


def _viewer_sink(rec: rr.RecordingStream, port: int) -> rr.GrpcSink:
    """Starts a viewer (or reuses the one on ``port``) and returns the sink streaming to it."""
    # ``recording`` matters even without connecting: with none, rr.spawn asks whether the (absent)
    # global recording is enabled and silently skips the spawn.
    rr.spawn(port=port, connect=False, executable_path=_rerun_executable(), recording=rec)
    return rr.GrpcSink(f"rerun+http://127.0.0.1:{port}/proxy")


@contextlib.contextmanager
def _open_stream(
    out: Path | None, *, spawn: bool, app_id: str, blueprint: rrb.Blueprint, port: int
) -> Iterator[rr.RecordingStream]:
    """A recording stream to ``out`` (atomically) and/or a spawned viewer, closed on exit.

    The file is written beside ``out`` under a temporary name and moved onto ``out`` only once
    the stream is closed with its footer; on any error the temporary file is removed, so
    ``out`` is either the complete new recording or untouched.
    """
    rec = rr.RecordingStream(app_id, recording_id=uuid.uuid4())
    if not rr.is_enabled(rec):
        raise RuntimeError("Rerun logging is disabled (RERUN=off in the environment?): nothing would be recorded")
    with contextlib.ExitStack() as stack:
        tmp = None
        if out is not None:  # the project's atomic write, so a killed replay's leftover is removed too
            out.parent.mkdir(parents=True, exist_ok=True)
            tmp = stack.enter_context(atomic_path(out))
        stack.callback(rec.disconnect)  # idempotent; releases the file before it is removed or moved
        sinks: list[rr.FileSink | rr.GrpcSink] = []
        if spawn:
            sinks.append(_viewer_sink(rec, port))
        if tmp is not None:
            sinks.append(rr.FileSink(tmp))
        rec.set_sinks(*sinks, default_blueprint=blueprint)
        yield rec
        rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
        rec.disconnect()  # closes the file and writes its footer
        if tmp is not None and not rr.bindings.check_for_rrd_footer(tmp):
            raise RuntimeError(f"Rerun closed {tmp} without its footer")


def write_recording(
    mj: mujoco.MjModel,
    time: np.ndarray,
    truth_qpos: np.ndarray,
    predictions: Mapping[str, np.ndarray],
    out: Path | str | None,
    *,
    truth_qvel: np.ndarray | None = None,
    predicted_qvel: Mapping[str, np.ndarray] | None = None,
    spawn: bool = False,
    app_id: str = "tendon-finger",
    title: str = "",
    spacing: float | None = None,
    port: int = DEFAULT_PORT,
    properties: Mapping[str, Mapping[str, Any]] | None = None,
) -> Path | None:
    """Writes a Rerun recording of the ground truth against each learned model.

    Everything is computed before the stream opens, so a failure in the physics neither leaves
    a file nor starts a viewer.

    Args:
        mj: the compiled model the trajectory belongs to (``pipeline.load(name).mj``).
        time: (T,) strictly increasing simulation times (s), the ``sim_time`` timeline.
        truth_qpos: (T, nq) MuJoCo's recorded joint positions (rad for hinges); finite.
        predictions: model name -> (T, nq) predicted joint positions. Non-finite rows (a diverged
            rollout) are plotted as gaps and drawn frozen at the last finite pose. The names
            ``truth`` and ``plots`` are reserved.
        out: the ``.rrd`` file to write (parents are created; replaced atomically), or None to
            only stream to a viewer.
        truth_qvel: (T, nv) recorded joint velocities (rad/s): enables kinetic and total energy.
        predicted_qvel: model name -> (T, nv) predicted joint velocities, for that model's
            kinetic and total energy. Without velocities a model has potential energy only.
        spawn: also start (or reuse) a Rerun viewer on ``port`` and stream the recording to it.
        app_id: the Rerun application id, under which the viewer groups recordings.
        title: the recording's name shown in the viewer (none if empty).
        spacing: distance along x between the side-by-side copies (m); default from the model's
            extent.
        port: the viewer's gRPC port when ``spawn``.
        properties: recording properties, name -> {field: value}: what the recording was made from
            (the dataset's sha256, each model's checkpoint and config); shown in the viewer's
            recording panel. Values that are not str, int, float or bool are stored as JSON.

    Returns:
        ``out`` as a Path, or None when only streaming to a viewer.

    Raises:
        ValueError: inputs of the wrong shape or kind (one-line message), or neither ``out``
            nor ``spawn``.
        RuntimeError: Rerun logging disabled, or the file could not be closed properly.
    """
    t, truth, preds, truth_v, pred_v = _validated(mj, time, truth_qpos, predictions, truth_qvel, predicted_qvel)
    if out is None and not spawn:
        raise ValueError("nothing to do: give out=<file.rrd>, spawn=True, or both")
    out_path = None if out is None else Path(out)
    gap = default_spacing(mj) if spacing is None else float(spacing)

    truth_kin = forward_kinematics(mj, truth)
    kins = {m: forward_kinematics(mj, hold_last_finite(q, mj.qpos0)) for m, q in preds.items()}
    mech = Mechanics(mj)
    energy = {TRUTH: mech.energies(truth, truth_v)}
    energy.update({m: mech.energies(q, pred_v.get(m)) for m, q in preds.items()})
    blueprint = build_blueprint(list(preds), qpos_labels(mj), _energy_terms(energy), qpos_branches(mj))

    with _open_stream(out_path, spawn=spawn, app_id=app_id, blueprint=blueprint, port=port) as rec:
        if title:
            rec.send_recording_name(title)
        for name, fields in (properties or {}).items():
            values = {k: v if isinstance(v, str | int | float | bool) else json.dumps(v) for k, v in fields.items()}
            rec.send_property(name, rr.AnyValues(**values))
        rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True, strict=True)  # MuJoCo is z-up
        copies = [(TRUTH, truth_kin, _truth_look())] + [(m, kins[m], _model_look(i)) for i, m in enumerate(preds)]
        for i, (name, kin, look) in enumerate(copies):
            root = entity_root(name)
            rec.log(root, rr.Transform3D(translation=[i * gap, 0.0, 0.0]), static=True, strict=True)
            _log_geometry(rec, root, mj, look)
            _log_bodies(rec, root, mj, t, kin)
            _log_tendons(rec, root, mj, t, kin, look)
            if name != TRUTH:
                # The ground truth again inside the model's own subtree: it shares the model's
                # offset and view, so the two overlap exactly where the prediction is right.
                ghost = f"{root}/ghost"
                _log_geometry(rec, ghost, mj, _ghost_look())
                _log_bodies(rec, ghost, mj, t, truth_kin)
                _log_tendons(rec, ghost, mj, t, truth_kin, _ghost_look())
        _log_plots(rec, mj, t, truth, preds, energy)
    return out_path
