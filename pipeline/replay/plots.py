"""The time series of a recording, the truth and every model on each plot:

    /plots/joints/<joint>                    Scalars: joint positions (rad, or m for slides)
    /plots/joints/<joint>/observed           Scalars as points: a real finger's measured angles (recorded logs)
    /plots/energy/{potential,kinetic,total}  Scalars: energies (J)
    /plots/error                             Scalars: RMS over qpos of q_pred - q_true per model
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import rerun as rr

from pipeline.replay.content import PLOTS, TRUTH, RecordingContent, time_index
from pipeline.replay.scene import qpos_labels, rms_error
from pipeline.replay.style import plot_colors
from pipeline.sim.mechanics import Energies, Mechanics

ENERGY_TERMS = ("potential", "kinetic", "total")


def energies(content: RecordingContent) -> dict[str, Energies]:
    """Each copy's energies: ``truth`` first, then every model; kinetic and total only with velocities."""
    mech = Mechanics(content.mj)
    energy = {TRUTH: mech.energies(content.truth_qpos, content.truth_qvel)}
    energy.update({m: mech.energies(q, content.predicted_qvel.get(m)) for m, q in content.predictions.items()})
    return energy


def energy_terms(energy: Mapping[str, Energies]) -> list[str]:
    """The energy terms someone has: potential always, kinetic and total with velocities."""
    return [t for t in ENERGY_TERMS if any(e.term(t) is not None for e in energy.values())]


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
    rec.send_columns(path, indexes=time_index(time), columns=columns, strict=True)


def _log_points(rec: rr.RecordingStream, path: str, time: np.ndarray, values: np.ndarray, name: str,
                color: np.ndarray) -> None:
    """(T,) values as one series of points (measured samples, not a line)."""
    rec.log(path, rr.SeriesPoints(names=[name], colors=[color], markers=["circle"], marker_sizes=[2.0]),
            static=True, strict=True)
    rec.send_columns(path, indexes=time_index(time), columns=rr.Scalars.columns(scalars=_plottable(values)),
                     strict=True)


def log_plots(rec: rr.RecordingStream, content: RecordingContent, energy: Mapping[str, Energies]) -> None:
    """Joint angles, energies and the running error as time series under ``/plots``.

    Args:
        rec: the open stream.
        content: what the recording shows.
        energy: ``energies(content)``.
    """
    time, truth_qpos, predictions = content.time, content.truth_qpos, content.predictions
    models = list(predictions)
    names = [content.reference, *models]
    colors = plot_colors(len(models))
    for j, label in enumerate(qpos_labels(content.mj)):
        path = f"/{PLOTS}/joints/{rr.escape_entity_path_part(label)}"
        if content.measured:  # measured samples are points; each model's rollout a line through them
            _log_points(rec, f"{path}/observed", time, truth_qpos[:, j], content.reference, colors[0])
            if models:
                _log_series(rec, path, time, np.column_stack([predictions[m][:, j] for m in models]), models,
                            colors[1:])
            continue
        values = np.column_stack([truth_qpos[:, j]] + [predictions[m][:, j] for m in models])
        _log_series(rec, path, time, values, names, colors)
    for term in energy_terms(energy):
        nan = np.full(len(time), np.nan)
        columns = [e.term(term) for e in energy.values()]
        values = np.column_stack([nan if c is None else c for c in columns])
        _log_series(rec, f"/{PLOTS}/energy/{term}", time, values, names, colors)
    if models:
        error = np.column_stack([rms_error(truth_qpos, predictions[m]) for m in models])
        _log_series(rec, f"/{PLOTS}/error", time, error, models, colors[1:])
