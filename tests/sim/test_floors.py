"""MuJoCo's floors: the model itself from the recorded initial states, with another integrator or
a perturbed start."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from pipeline.data.dataset import Dataset
from pipeline.evaluation.metrics import per_trajectory_errors
from pipeline.sim.floors import mujoco_floor, perturb
from pipeline.sim.models import from_xml


def test_mujoco_floor_against_itself_is_exactly_zero(finger_h5):
    ds = Dataset(finger_h5)
    a = ds.read("test", ["q", "qdot", "ctrl", "q_ind", "p_ind"])
    args = (ds.model_xml, a["q"][:, 0], a["qdot"][:, 0], a["ctrl"], int(ds.attrs["record_every"]))
    one, two = mujoco_floor(*args, reduced=True, threads=1), mujoco_floor(*args, reduced=True, threads=2)
    for k in range(2):
        errors = per_trajectory_errors(two[k], one[k])
        assert np.all(errors["rmse"] == 0) and np.all(errors["mae"] == 0)
        # the floor recompiles the stored MJCF, whose text rounds a few derived fields (body_iquat ~1e-17)
        np.testing.assert_allclose(one[k], a[("q_ind", "p_ind")[k]], rtol=0, atol=1e-12)
    mj = from_xml(ds.model_xml)
    q0, _ = perturb(mj, a["q"][:, 0], a["qdot"][:, 0], 1e-6)
    assert q0[0, 3] == pytest.approx(0.7 * q0[0, 2], abs=1e-15)  # the dependent joint follows the equality
    moved = mujoco_floor(*args, reduced=True, perturbation=1e-6)
    other = mujoco_floor(*args, reduced=True, integrator=mujoco.mjtIntegrator.mjINT_IMPLICITFAST)
    for q, bound in ((moved[0], 1e-4), (other[0], 1e-2)):
        rmse = per_trajectory_errors(q, a["q_ind"])["rmse"]
        assert 0 < rmse.max() < bound
