"""A recording's default layout: one 3D view per copy in a row above the joint, error and energy plots."""

from __future__ import annotations

import math
from collections.abc import Sequence

import rerun as rr
import rerun.blueprint as rrb

from pipeline.replay.content import PLOTS, TIMELINE, TRUTH, entity_root


def _joint_grid(labels: Sequence[str], name: str, legend: bool) -> rrb.Grid:
    views = [rrb.TimeSeriesView(origin=f"/{PLOTS}/joints/{rr.escape_entity_path_part(label)}", name=label,
                                plot_legend=None if legend else rrb.PlotLegend(visible=False)) for label in labels]
    return rrb.Grid(*views, grid_columns=max(1, math.ceil(math.sqrt(len(views)))), name=name)


def build_blueprint(
    model_names: Sequence[str], joint_labels: Sequence[str], energy_terms: Sequence[str] = ("potential",),
    joint_groups: Sequence[str] | None = None, measured: bool = False,
) -> rrb.Blueprint:
    """The default layout: one 3D view per copy in a row above the plots.

    Args:
        model_names: the learned models, in display order (the ground truth comes first).
        joint_labels: ``qpos_labels(mj)``: one plot each.
        energy_terms: the energy plots present, a subset of ``pipeline.replay.plots.ENERGY_TERMS``.
        joint_groups: ``qpos_branches(mj)``: with more than one branch (a hand's fingers), a tab
            of joint plots per branch instead of one grid.
        measured: the reference copy is a real finger's observed angles (recorded logs), not MuJoCo's truth.
    """
    reference, ghost = ("observed angles", "observed") if measured else ("MuJoCo (truth)", "truth")
    views_3d = [rrb.Spatial3DView(origin=entity_root(TRUTH), name=reference)]
    views_3d += [rrb.Spatial3DView(origin=entity_root(m), name=f"{m} (ghost: {ghost})") for m in model_names]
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
