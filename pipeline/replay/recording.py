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

What a recording shows is a ``pipeline.replay.content.RecordingContent``; ``write_recording`` writes it.
"""

from __future__ import annotations

import json
from pathlib import Path

import rerun as rr

from pipeline.replay.blueprint import build_blueprint
from pipeline.replay.content import RecordingContent
from pipeline.replay.plots import energies, energy_terms, log_plots
from pipeline.replay.scene import default_spacing, qpos_branches, qpos_labels
from pipeline.replay.spatial import kinematics, log_copies
from pipeline.replay.stream import DEFAULT_PORT, open_stream


def _log_properties(rec: rr.RecordingStream, content: RecordingContent) -> None:
    """The recording's name and its properties, shown in the viewer's recording panel."""
    if content.title:
        rec.send_recording_name(content.title)
    for name, fields in content.properties.items():
        values = {k: v if isinstance(v, str | int | float | bool) else json.dumps(v) for k, v in fields.items()}
        rec.send_property(name, rr.AnyValues(**values))


def write_recording(
    content: RecordingContent,
    out: Path | str | None,
    *,
    spawn: bool = False,
    app_id: str = "tendon-finger",
    spacing: float | None = None,
    port: int = DEFAULT_PORT,
) -> Path | None:
    """Writes a Rerun recording of the ground truth against each learned model.

    Everything is computed before the stream opens, so a failure in the physics neither leaves
    a file nor starts a viewer.

    Args:
        content: what the recording shows (the trajectory, the predictions, title and properties).
        out: the ``.rrd`` file to write (parents are created; replaced atomically), or None to
            only stream to a viewer.
        spawn: also start (or reuse) a Rerun viewer on ``port`` and stream the recording to it.
        app_id: the Rerun application id, under which the viewer groups recordings.
        spacing: distance along x between the side-by-side copies (m); default from the model's
            extent.
        port: the viewer's gRPC port when ``spawn``.

    Returns:
        ``out`` as a Path, or None when only streaming to a viewer.

    Raises:
        ValueError: neither ``out`` nor ``spawn``.
        RuntimeError: Rerun logging disabled, or the file could not be closed properly.
    """
    if out is None and not spawn:
        raise ValueError("nothing to do: give out=<file.rrd>, spawn=True, or both")
    out_path = None if out is None else Path(out)
    mj = content.mj
    gap = default_spacing(mj) if spacing is None else float(spacing)
    kins = kinematics(content)
    energy = energies(content)
    blueprint = build_blueprint(list(content.predictions), qpos_labels(mj), energy_terms(energy), qpos_branches(mj),
                                measured=content.measured)

    with open_stream(out_path, spawn=spawn, app_id=app_id, blueprint=blueprint, port=port) as rec:
        _log_properties(rec, content)
        log_copies(rec, content, kins, gap)
        log_plots(rec, content, energy)
    return out_path
