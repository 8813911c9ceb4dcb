"""Rerun recordings: read back with the SDK's own reader (``rerun.chunk.RrdReader``) and checked
against MuJoCo's forward kinematics."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from pipeline import load
from pipeline.replay import recording, stream
from pipeline.replay.content import TIMELINE, RecordingContent
from pipeline.replay.recording import write_recording
from pipeline.replay.scene import forward_kinematics, qpos_labels, spatial_tendons
from pipeline.replay.spatial import body_names

STEPS = 40
SHAPE_COLUMNS = {
    mujoco.mjtGeom.mjGEOM_CAPSULE: "Capsules3D:lengths",
    mujoco.mjtGeom.mjGEOM_CYLINDER: "Cylinders3D:lengths",
    mujoco.mjtGeom.mjGEOM_SPHERE: "Ellipsoids3D:half_sizes",
    mujoco.mjtGeom.mjGEOM_ELLIPSOID: "Ellipsoids3D:half_sizes",
    mujoco.mjtGeom.mjGEOM_BOX: "Boxes3D:half_sizes",
    mujoco.mjtGeom.mjGEOM_PLANE: "Boxes3D:half_sizes",
    mujoco.mjtGeom.mjGEOM_MESH: "Mesh3D:vertex_positions",
}

# Every primitive plus a mesh, hidden geoms that must be skipped, and a pulley tendon (two branches).
SHAPES_XML = """
<mujoco model="shapes">
  <asset>
    <mesh name="tetra" vertex="0 0 0  0.02 0 0  0 0.02 0  0 0 0.02"/>
  </asset>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 1" pos="0 0 -0.2"/>
    <site name="anchor" pos="0 0 0.1"/>
    <body name="arm">
      <joint name="hinge" axis="0 1 0"/>
      <geom name="box" type="box" size="0.01 0.02 0.03"/>
      <geom name="ball" type="sphere" size="0.01" pos="0.05 0 0"/>
      <geom name="can" type="cylinder" size="0.01 0.02" pos="0 0.05 0"/>
      <geom name="egg" type="ellipsoid" size="0.01 0.02 0.03" pos="0 0 0.05"/>
      <geom name="tetra" type="mesh" mesh="tetra" pos="0.05 0.05 0"/>
      <geom name="hidden" type="sphere" size="0.01" group="3"/>
      <geom name="invisible" type="sphere" size="0.01" rgba="1 1 1 0"/>
      <site name="left" pos="-0.05 0 0"/>
      <site name="right" pos="0.05 0 0"/>
    </body>
  </worldbody>
  <tendon>
    <spatial name="sling">
      <site site="anchor"/>
      <site site="left"/>
      <pulley divisor="2"/>
      <site site="anchor"/>
      <site site="right"/>
    </spatial>
  </tendon>
</mujoco>
"""

# A strap from a world site over a world post to a swinging arm: wrapped (4 points) only for
# some angles, straight (2 points) otherwise.
WRAP_XML = """
<mujoco model="wrap">
  <worldbody>
    <geom name="post" type="cylinder" size="0.02 0.03" quat="0.7071068 0.7071068 0 0" contype="0" conaffinity="0"/>
    <site name="top" pos="0 0 0.1"/>
    <body name="arm">
      <joint name="hinge" axis="0 1 0"/>
      <geom name="rod" type="capsule" fromto="0 0 0 0.1 0 0" size="0.005" contype="0" conaffinity="0"/>
      <site name="end" pos="0.1 0 0"/>
    </body>
  </worldbody>
  <tendon>
    <spatial name="strap">
      <site site="top"/>
      <geom geom="post"/>
      <site site="end"/>
    </spatial>
  </tendon>
</mujoco>
"""


# ----------------------------------------------------------------------------- helpers


def rollout(mj: mujoco.MjModel, steps: int = STEPS, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(time, qpos, qvel) of a free MuJoCo motion from a random start: the ground truth."""
    rng = np.random.default_rng(seed)
    data = mujoco.MjData(mj)
    data.qpos[:] = rng.uniform(-0.3, 0.3, mj.nq)
    data.qvel[:] = rng.uniform(-1.0, 1.0, mj.nv)
    qpos, qvel = np.empty((steps, mj.nq)), np.empty((steps, mj.nv))
    for k in range(steps):
        qpos[k], qvel[k] = data.qpos, data.qvel
        mujoco.mj_step(mj, data)
    return np.arange(steps) * mj.opt.timestep, qpos, qvel


def read_recording(path: Path) -> dict[str, list[pa.RecordBatch]]:
    """Entity path -> its chunks as Arrow record batches, from the file's recording store."""
    chunks: dict[str, list[pa.RecordBatch]] = {}
    for chunk in RrdReader(path).stream():
        chunks.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    return chunks


def blueprint_views(path: Path) -> dict[str, str]:
    """Space origin -> view class ("3D", "TimeSeries") of every view in the file's blueprint."""
    reader = RrdReader(path)
    views = {}
    for chunk in reader.stream(store=reader.blueprints()[0]):
        batch = chunk.to_record_batch()
        if "ViewBlueprint:space_origin" in batch.schema.names:
            (origin,) = batch.column("ViewBlueprint:space_origin")[0].as_py()
            (kind,) = batch.column("ViewBlueprint:class_identifier")[0].as_py()
            views[origin] = kind
    return views


def temporal(batches: list[pa.RecordBatch]) -> list[pa.RecordBatch]:
    return [b for b in batches if TIMELINE in b.schema.names]


def static_column(batches: list[pa.RecordBatch], column: str) -> list:
    """The one static value of ``column`` (a list of instances)."""
    values = [
        b.column(column)[0].as_py() for b in batches if TIMELINE not in b.schema.names and column in b.schema.names
    ]
    assert len(values) == 1, f"expected one static {column}, got {len(values)}"
    return values[0]


def row_at(batches: list[pa.RecordBatch], column: str, time: float) -> list:
    """The value of ``column`` in the row logged at ``time`` (s)."""
    for batch in temporal(batches):
        if column not in batch.schema.names:
            continue
        ns = batch.column(TIMELINE).cast(pa.int64()).to_numpy()
        hits = np.flatnonzero(np.abs(ns - time * 1e9) < 1.0)
        if len(hits):
            return batch.column(column)[int(hits[0])].as_py()
    raise AssertionError(f"no {column} row at t={time}")


def temporal_rows(batches: list[pa.RecordBatch]) -> int:
    return sum(b.num_rows for b in temporal(batches))


def same_rotation(xyzw: list[float], wxyz: np.ndarray) -> bool:
    q = np.asarray(xyzw)[[3, 0, 1, 2]]
    return bool(np.allclose(q, wxyz, atol=2e-6) or np.allclose(q, -wxyz, atol=2e-6))


def visible_geoms(mj: mujoco.MjModel) -> list[int]:
    return [g for g in range(mj.ngeom) if mj.geom_group[g] < 3 and mj.geom_rgba[g, 3] > 0]


def geom_path(mj: mujoco.MjModel, root: str, g: int) -> str:
    body = body_names(mj)[mj.geom_bodyid[g]]
    return f"{root}/bodies/{body}/geoms/{mujoco.mj_id2name(mj, mujoco.mjtObj.mjOBJ_GEOM, g)}"


# ----------------------------------------------------------------------------- tests


@pytest.mark.parametrize("name", ["joint", "finger", "hand"])
def test_smoke_recording_holds_every_body_series_and_footer(name: str, tmp_path: Path) -> None:
    mj = load(name).mj
    time, truth, truth_v = rollout(mj)
    predictions = {"nn": truth + 0.1, "hnn": truth - 0.05}
    out = tmp_path / "sub" / f"{name}.rrd"

    content = RecordingContent(mj, time, truth, predictions, truth_qvel=truth_v, predicted_qvel={"nn": truth_v})
    assert write_recording(content, out) == out

    data = out.read_bytes()
    assert data[:4] == b"RRF2" and b"RRF2FOOT" in data[-32:], "the file lacks its rrd header or footer"
    assert rr.bindings.check_for_rrd_footer(out)
    reader = RrdReader(out)
    assert len(reader.recordings()) == 1 and len(reader.blueprints()) == 1
    assert "sim_time" in str(reader.store().schema())  # the footer's manifest loads the whole store
    assert list(tmp_path.rglob("*.tmp")) == []

    chunks = read_recording(out)
    for root in ["/truth", "/nn", "/hnn", "/nn/ghost", "/hnn/ghost"]:
        for body in body_names(mj):
            assert temporal_rows(chunks[f"{root}/bodies/{body}"]) == STEPS, (root, body)
        for g in visible_geoms(mj):
            assert SHAPE_COLUMNS[mujoco.mjtGeom(mj.geom_type[g])] in chunks[geom_path(mj, root, g)][0].schema.names
        for i in spatial_tendons(mj):
            tendon = mujoco.mj_id2name(mj, mujoco.mjtObj.mjOBJ_TENDON, i)
            assert temporal_rows(chunks[f"{root}/tendons/{tendon}"]) == STEPS
    # The site-routed tendons are drawn; the invisible fixed couplings are not.
    routed = [i for i in range(mj.ntendon) if mj.wrap_type[mj.tendon_adr[i]] == mujoco.mjtWrap.mjWRAP_SITE]
    assert spatial_tendons(mj) == routed and (len(routed) > 0) == (name != "joint")

    for label in qpos_labels(mj):
        series = chunks[f"/plots/joints/{label}"]
        assert temporal_rows(series) == STEPS
        assert static_column(series, "SeriesLines:names") == ["MuJoCo", "nn", "hnn"]
        rows = np.array([r for b in temporal(series) for r in b.column("Scalars:scalars").to_pylist()])
        ns = np.concatenate([b.column(TIMELINE).cast(pa.int64()).to_numpy() for b in temporal(series)])
        np.testing.assert_allclose(ns, time * 1e9, atol=1.0)  # one row per recorded step, at its time
        j = qpos_labels(mj).index(label)
        np.testing.assert_allclose(
            rows, np.column_stack([truth[:, j], predictions["nn"][:, j], predictions["hnn"][:, j]])
        )
    for term in ["potential", "kinetic", "total"]:
        assert temporal_rows(chunks[f"/plots/energy/{term}"]) == STEPS
    assert temporal_rows(chunks["/plots/error"]) == STEPS

    # The default blueprint: a 3D view per copy, a plot per joint, the error and the energies.
    views = blueprint_views(out)
    assert {o: k for o, k in views.items() if k == "3D"} == {"/truth": "3D", "/nn": "3D", "/hnn": "3D"}
    plots = {f"/plots/joints/{label}" for label in qpos_labels(mj)} | {"/plots/error"}
    plots |= {f"/plots/energy/{term}" for term in ["potential", "kinetic", "total"]}
    assert {o for o, k in views.items() if k == "TimeSeries"} == plots


def test_body_transforms_equal_mujoco_forward_kinematics(tmp_path: Path) -> None:
    mj = load("finger").mj
    time, truth, _ = rollout(mj)
    predicted = truth + 0.1  # a fake learner, 0.1 rad off in every joint
    out = write_recording(RecordingContent(mj, time, truth, {"nn": predicted}), tmp_path / "finger.rrd")
    chunks = read_recording(out)

    data = mujoco.MjData(mj)
    for k in [0, 17, STEPS - 1]:
        for root, q in [("/nn", predicted[k]), ("/nn/ghost", truth[k]), ("/truth", truth[k])]:
            data.qpos[:] = q
            mujoco.mj_kinematics(mj, data)
            for b, body in enumerate(body_names(mj)):
                entity = chunks[f"{root}/bodies/{body}"]
                (translation,) = row_at(entity, "Transform3D:translation", time[k])
                (quaternion,) = row_at(entity, "Transform3D:quaternion", time[k])
                np.testing.assert_allclose(translation, data.xpos[b], atol=1e-6, err_msg=f"{root} {body} t={time[k]}")
                assert same_rotation(quaternion, data.xquat[b]), (root, body, quaternion, data.xquat[b])
        # The tendon path runs through its sites, as MuJoCo computes them for the predicted q.
        data.qpos[:] = predicted[k]
        mujoco.mj_kinematics(mj, data)
        flexor = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_TENDON, "flexor")
        wraps = slice(mj.tendon_adr[flexor], mj.tendon_adr[flexor] + mj.tendon_num[flexor])
        sites = mj.wrap_objid[wraps]  # the flexor is routed through sites only
        (strip,) = row_at(chunks["/nn/tendons/flexor"], "LineStrips3D:strips", time[k])
        np.testing.assert_allclose(strip, data.site_xpos[sites], atol=1e-6)

    # Geometry is static, in its body's frame: MuJoCo's centred capsule becomes Rerun's capsule
    # starting half a length below the geom frame.
    g = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_GEOM, "proximal")
    geom = chunks["/nn/bodies/proximal/geoms/proximal"]
    np.testing.assert_allclose(static_column(geom, "Transform3D:translation")[0], mj.geom_pos[g], atol=1e-7)
    assert same_rotation(static_column(geom, "Transform3D:quaternion")[0], mj.geom_quat[g])
    radius, half = mj.geom_size[g][:2]
    np.testing.assert_allclose(static_column(geom, "Capsules3D:lengths"), [2 * half], rtol=1e-6)
    np.testing.assert_allclose(static_column(geom, "Capsules3D:radii"), [radius], rtol=1e-6)
    np.testing.assert_allclose(static_column(geom, "Capsules3D:translations"), [[0, 0, -half]], atol=1e-7)
    # Copies stand side by side, the ground truth first.
    assert static_column(chunks["/truth"], "Transform3D:translation") == [[0.0, 0.0, 0.0]]
    assert static_column(chunks["/nn"], "Transform3D:translation")[0][0] > 0


def test_every_geom_type_and_pulley_tendon(tmp_path: Path) -> None:
    mj = mujoco.MjModel.from_xml_string(SHAPES_XML)  # energy flag off: energies use a copy
    time = np.arange(5) * 0.01
    truth = np.linspace(0.0, 0.5, 5)[:, None]
    out = write_recording(RecordingContent(mj, time, truth, {"nn": truth + 0.2}), tmp_path / "shapes.rrd")
    assert not mj.opt.enableflags & int(mujoco.mjtEnableBit.mjENBL_ENERGY), "the caller's model was changed"
    chunks = read_recording(out)

    for name in ["floor", "box", "ball", "can", "egg", "tetra"]:
        g = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_GEOM, name)
        assert SHAPE_COLUMNS[mujoco.mjtGeom(mj.geom_type[g])] in chunks[geom_path(mj, "/nn", g)][0].schema.names
    for name in ["hidden", "invisible"]:
        assert not any(path.endswith(f"/geoms/{name}") for path in chunks)
    mesh = chunks["/nn/bodies/arm/geoms/tetra"]
    assert len(static_column(mesh, "Mesh3D:vertex_positions")) == mj.mesh_vertnum[0]
    assert len(static_column(mesh, "Mesh3D:triangle_indices")) == mj.mesh_facenum[0]
    np.testing.assert_allclose(
        static_column(chunks["/nn/bodies/arm/geoms/box"], "Boxes3D:half_sizes"), [[0.01, 0.02, 0.03]]
    )

    # A pulley splits the path: two strips per step, anchor -> left and anchor -> right.
    strips = row_at(chunks["/truth/tendons/sling"], "LineStrips3D:strips", time[0])
    assert len(strips) == 2 and [len(s) for s in strips] == [2, 2]
    np.testing.assert_allclose(strips[0][0], [0, 0, 0.1], atol=1e-7)
    assert temporal_rows(chunks["/truth/tendons/sling"]) == 5
    # Without velocities there is potential energy only.
    assert "/plots/energy/potential" in chunks and "/plots/energy/kinetic" not in chunks


def test_tendon_paths_of_varying_length_are_columns(tmp_path: Path) -> None:
    mj = mujoco.MjModel.from_xml_string(WRAP_XML)
    time = np.arange(9) * 0.01
    truth = np.linspace(0.0, 2.0, 9)[:, None]
    path = forward_kinematics(mj, truth).tendons[0]
    assert set(path.strip_sizes.tolist()) == {2, 4} and path.step_strips.tolist() == [1] * 9
    content = RecordingContent(mj, time, truth, {"nn": truth[::-1].copy()})
    chunks = read_recording(write_recording(content, tmp_path / "wrap.rrd"))
    strap = chunks["/truth/tendons/strap"]
    assert temporal_rows(strap) == 9
    for k in range(9):
        (strip,) = row_at(strap, "LineStrips3D:strips", time[k])
        np.testing.assert_allclose(strip, path.at(k)[0], atol=1e-6)
        np.testing.assert_allclose(strip[0], [0, 0, 0.1], atol=1e-7)  # starts at the world site


def test_forward_kinematics_is_mujocos() -> None:
    mj = load("finger").mj
    _, qpos, _ = rollout(mj, steps=5)
    kin = forward_kinematics(mj, qpos)
    assert kin.body_pos.shape == (5, mj.nbody, 3) and kin.body_quat.shape == (5, mj.nbody, 4)
    data = mujoco.MjData(mj)
    for k in range(5):
        data.qpos[:] = qpos[k]
        mujoco.mj_forward(mj, data)
        np.testing.assert_allclose(kin.body_pos[k], data.xpos)
        np.testing.assert_allclose(kin.body_quat[k], data.xquat)


def test_diverged_prediction_freezes_the_body_and_gaps_the_plot(tmp_path: Path) -> None:
    mj = load("finger").mj
    time, truth, _ = rollout(mj, steps=10)
    predicted = truth + 0.1
    predicted[6:] = np.nan
    predicted[8, 0] = np.inf
    out = write_recording(RecordingContent(mj, time, truth, {"node": predicted}), tmp_path / "diverged.rrd")
    chunks = read_recording(out)
    frozen = row_at(chunks["/node/bodies/distal"], "Transform3D:translation", time[9])
    last = row_at(chunks["/node/bodies/distal"], "Transform3D:translation", time[5])
    np.testing.assert_allclose(frozen, last)
    assert np.isnan(row_at(chunks["/plots/joints/mcp"], "Scalars:scalars", time[7])[1])
    assert np.isnan(row_at(chunks["/plots/joints/mcp_abd"], "Scalars:scalars", time[8])[1])  # inf -> gap


def _bad_inputs(mj: mujoco.MjModel) -> list[tuple[dict, str]]:
    time, truth, truth_v = rollout(mj, steps=10)
    good = {"time": time, "truth_qpos": truth, "predictions": {"nn": truth}}
    return [
        ({**good, "truth_qpos": truth[:, :3]}, r"expected truth_qpos of shape (T=10, nq=4), got (10, 3)"),
        ({**good, "time": time[:, None]}, r"expected time of shape (T,) with T >= 1, got (10, 1)"),
        ({**good, "predictions": {"nn": truth[:9]}}, r"expected predictions['nn'] of shape (T=10, nq=4), got (9, 4)"),
        ({**good, "truth_qvel": truth_v[:, :2]}, r"expected truth_qvel of shape (T=10, nv=4), got (10, 2)"),
        (
            {**good, "predicted_qvel": {"nn": truth_v.T}},
            r"expected predicted_qvel['nn'] of shape (T=10, nv=4), got (4, 10)",
        ),
        ({**good, "predicted_qvel": {"hnn": truth_v}}, "predicted_qvel has model 'hnn' that predictions lacks: ['nn']"),
        ({**good, "predictions": {"truth": truth}}, "model name 'truth' is reserved"),
        ({**good, "time": time[::-1]}, "expected strictly increasing time values"),
        ({**good, "truth_qpos": np.where(truth > 0, np.nan, truth)}, "expected finite truth_qpos, got NaN or inf"),
    ]


@pytest.mark.parametrize("case", range(9))
def test_bad_inputs_are_rejected_with_one_line(case: int, tmp_path: Path) -> None:
    mj = load("finger").mj
    kwargs, message = _bad_inputs(mj)[case]
    out = tmp_path / "bad.rrd"
    with pytest.raises(ValueError) as err:
        write_recording(RecordingContent(mj, **kwargs), out)
    assert str(err.value).startswith(message) and "\n" not in str(err.value)
    assert list(tmp_path.iterdir()) == []


def test_nothing_to_do_is_rejected() -> None:
    mj = load("joint").mj
    time, truth, _ = rollout(mj, steps=3)
    with pytest.raises(ValueError, match="nothing to do"):
        write_recording(RecordingContent(mj, time, truth, {}), None)


def test_error_mid_write_leaves_no_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    mj = load("finger").mj
    time, truth, _ = rollout(mj, steps=10)
    out = tmp_path / "finger.rrd"

    def fail(*args, **kwargs):
        raise RuntimeError("disk on fire")

    # The 3D data is already in the stream when the plots fail.
    monkeypatch.setattr(recording, "log_plots", fail)
    with pytest.raises(RuntimeError, match="disk on fire"):
        write_recording(RecordingContent(mj, time, truth, {"nn": truth}), out)
    assert list(tmp_path.iterdir()) == []

    out.write_bytes(b"previous recording")
    with pytest.raises(RuntimeError, match="disk on fire"):
        write_recording(RecordingContent(mj, time, truth, {"nn": truth}), out)
    assert list(tmp_path.iterdir()) == [out] and out.read_bytes() == b"previous recording"


def test_spawn_streams_to_the_viewer_sink(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # No viewer headless: stand a file in for the viewer's gRPC sink.
    viewer = tmp_path / "viewer.rrd"
    monkeypatch.setattr(stream, "_viewer_sink", lambda rec, port: rr.FileSink(viewer))
    mj = load("joint").mj
    time, truth, _ = rollout(mj, steps=5)
    content = RecordingContent(mj, time, truth, {"nn": truth}, title="joint replay")
    assert write_recording(content, None, spawn=True) is None
    assert list(tmp_path.iterdir()) == [viewer]
    assert len(RrdReader(viewer).blueprints()) == 1
    chunks = read_recording(viewer)
    assert temporal_rows(chunks["/nn/bodies/link"]) == 5
    assert static_column(chunks["/__properties"], "RecordingInfo:name") == ["joint replay"]


def test_a_model_with_every_geom_hidden_shows_its_collision_geoms(tmp_path: Path) -> None:
    """A hand stripped of its visual meshes keeps collision geoms in group 3 only: they are drawn, opaque."""
    mj = mujoco.MjModel.from_xml_string("""
<mujoco><worldbody><body name="arm"><joint name="hinge" axis="0 1 0"/>
  <geom name="collider" type="capsule" fromto="0 0 0 0 0 0.2" size="0.01" group="3" rgba="1 0 0 0"/>
  <geom name="marker" type="sphere" size="0.01" group="4" contype="0" conaffinity="0"/>
</body></worldbody></mujoco>""")
    time = np.arange(3) * 0.01
    truth = np.zeros((3, 1))
    content = RecordingContent(mj, time, truth, {"nn": truth})
    chunks = read_recording(write_recording(content, tmp_path / "stripped.rrd"))
    collider = chunks["/truth/bodies/arm/geoms/collider"]  # drawn in its own colour
    assert static_column(collider, "Capsules3D:colors")[0] & 0xFF == 0xFF  # drawn opaque, not at alpha 0
    assert not any(path.endswith("/geoms/marker") for path in chunks)  # no collision: still hidden


def _blueprint_parts(path: Path) -> tuple[list[str], int]:
    """Display names of the blueprint's containers, and how many views hide their legend."""
    reader = RrdReader(path)
    names, hidden = [], 0
    for chunk in reader.stream(store=reader.blueprints()[0]):
        batch = chunk.to_record_batch()
        if "ContainerBlueprint:display_name" in batch.schema.names:
            names += batch.column("ContainerBlueprint:display_name")[0].as_py()
        if "PlotLegend:visible" in batch.schema.names:
            hidden += batch.column("PlotLegend:visible")[0].as_py() == [False]
    return names, hidden


WRIST_HAND = """
<mujoco>
  <worldbody>
    <body name="forearm">
      <geom type="capsule" size="0.02 0.1"/>
      <body name="carpus" pos="0 0 0.2">
        <joint name="flex" type="hinge" axis="0 1 0"/>
        <geom type="sphere" size="0.02"/>
        <body name="hub" pos="0 0 0.05">
          <joint name="deviate" type="hinge" axis="1 0 0"/>
          <geom type="box" size="0.04 0.01 0.04"/>
          <body name="first" pos="-0.03 0 0.05">
            <joint name="first_a" type="hinge" axis="0 1 0"/>
            <geom type="capsule" size="0.008 0.02"/>
            <body name="first_tip" pos="0 0 0.04">
              <joint name="first_b" type="hinge" axis="0 1 0"/>
              <geom type="capsule" size="0.007 0.015"/>
            </body>
          </body>
          <body name="second" pos="0.03 0 0.05">
            <joint name="second_a" type="hinge" axis="0 1 0"/>
            <geom type="capsule" size="0.008 0.02"/>
          </body>
          <body name="rigid" pos="0 0.02 0">
            <geom type="sphere" size="0.01"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def test_fingers_below_a_wrist_are_a_tab_each_and_the_wrist_one_more(tmp_path: Path) -> None:
    """The branching is found wherever the tree splits, below jointed trunk bodies (a wrist), whatever
    the bodies are called; a jointless branch (a rigid pad on the palm) makes no tab."""
    from pipeline.replay.scene import qpos_branches

    mj = mujoco.MjModel.from_xml_string(WRIST_HAND)
    groups = dict(zip(qpos_labels(mj), qpos_branches(mj), strict=True))
    assert groups == {"flex": "carpus", "deviate": "carpus", "first_a": "first", "first_b": "first",
                      "second_a": "second"}
    q = np.tile(mj.qpos0, (3, 1))
    content = RecordingContent(mj, np.arange(3) * 0.01, q, {"nn": q})
    names, _ = _blueprint_parts(write_recording(content, tmp_path / "wrist.rrd"))
    assert {"joints", "carpus", "first", "second"} <= set(names)


def test_the_hands_joint_plots_are_a_tab_per_finger_without_legends(tmp_path: Path) -> None:
    from pipeline.replay.scene import qpos_branches

    hand, finger = load("hand").mj, load("finger").mj
    groups = qpos_branches(hand)
    assert sorted(set(groups)) == ["index_base", "little_base", "middle_base", "ring_base", "thumb_base"]
    assert all(groups.count(g) == 4 for g in set(groups))  # four joints per finger, read off the body tree
    assert set(qpos_branches(finger)) == {"proximal"}  # a serial chain is one group
    time = np.arange(3) * 0.01
    q = np.tile(hand.qpos0, (3, 1))
    content = RecordingContent(hand, time, q, {"nn": q})
    names, hidden = _blueprint_parts(write_recording(content, tmp_path / "hand.rrd"))
    assert {"joints", *set(groups)} <= set(names) and hidden == hand.nq
    q = np.tile(finger.qpos0, (3, 1))
    content = RecordingContent(finger, time, q, {"nn": q})
    names, hidden = _blueprint_parts(write_recording(content, tmp_path / "finger.rrd"))
    assert not set(names) & {"proximal"} and hidden == 0  # one grid, four plots with their legends


def test_observed_angles_are_measured_points_beside_each_models_line(tmp_path: Path) -> None:
    mj = load("finger").mj
    time, truth, truth_v = rollout(mj)
    observed = truth + 1e-3 * np.random.default_rng(0).standard_normal(truth.shape)
    out = tmp_path / "observed.rrd"
    write_recording(RecordingContent(mj, time, observed, {"sysid": truth}, truth_qvel=truth_v, measured=True), out)
    chunks = read_recording(out)
    for label in qpos_labels(mj):
        joint = f"/plots/joints/{rr.escape_entity_path_part(label)}"
        points, lines = chunks[f"{joint}/observed"], chunks[joint]
        assert static_column(points, "SeriesPoints:names") == ["observed"]
        assert static_column(lines, "SeriesLines:names") == ["sysid"]  # the model alone: a line through the points
        assert temporal_rows(points) == STEPS
    assert "3D" in blueprint_views(out).values()
