"""A start estimated by the model's own rollout over the observed prefix (pipeline.runs.estimate): exact on
noiseless angles, better than the smoother on noisy ones, and blind to everything past the judged start."""

from __future__ import annotations

import numpy as np

from pipeline import load
from pipeline.data import sensors
from pipeline.kinds.sysid import rollout
from pipeline.runs import estimate
from pipeline.sim.models import from_xml

DT, EVERY, RECORDS = 0.01, 10, 51


def _joint(n: int, seed: int):
    mj = from_xml(load("joint").xml)
    rng = np.random.default_rng(seed)
    q0, v0 = rng.uniform(-0.5, 0.5, (n, 1)), rng.uniform(-1, 1, (n, 1))
    ctrl = rng.uniform(-1, 1, (n, RECORDS, 1))

    def roll(q: np.ndarray, v: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        return rollout(mj, q, v, ctrl if rows is None else ctrl[rows], EVERY)[0]

    return roll, q0, v0


def test_on_noiseless_angles_the_fit_finds_the_true_start():
    roll, q0, v0 = _joint(6, seed=0)
    q, v = estimate.fit_start(roll, roll(q0, v0), q0 + 0.05, v0 - 0.3)
    np.testing.assert_allclose(q, q0, atol=1e-8)
    np.testing.assert_allclose(v, v0, atol=1e-6)


def test_on_noisy_angles_the_fit_beats_the_smoother_at_the_judged_start():
    roll, q0, v0 = _joint(40, seed=1)
    truth = roll(q0, v0)
    observed = truth + np.random.default_rng(2).normal(0, 1e-3, truth.shape)
    t0 = RECORDS - 1
    guess = sensors.estimate_state(observed[:, : sensors.STATE_WINDOW], DT)
    q, v = estimate.fit_start(roll, observed, *guess)
    fitted_v_at_t0 = np.gradient(roll(q, v)[:, -3:, 0], DT, axis=1)[:, -1]  # the fitted rollout's rate at t0
    true_v_at_t0 = np.gradient(truth[:, -3:, 0], DT, axis=1)[:, -1]
    _, smoothed_v = sensors.estimate_state(observed[:, t0 + 1 - sensors.STATE_WINDOW : t0 + 1], DT,
                                           at=sensors.STATE_WINDOW - 1)
    fit_error = np.median(np.abs(fitted_v_at_t0 - true_v_at_t0))
    smoother_error = np.median(np.abs(smoothed_v[:, 0] - true_v_at_t0))
    assert fit_error < smoother_error / 5


def test_a_settled_fit_stops_rolling_out_and_ends_where_the_full_budget_would():
    roll, q0, v0 = _joint(8, seed=3)
    truth = roll(q0, v0)
    observed = truth + np.random.default_rng(4).normal(0, 1e-3, truth.shape)
    guess = sensors.estimate_state(observed[:, : sensors.STATE_WINDOW], DT)
    batches = []

    def counted(q, v, rows):
        batches.append(len(rows))
        return roll(q, v, rows)

    q, v = estimate.fit_start(counted, observed, *guess)
    q_all, v_all = estimate.fit_start(roll, observed, *guess, ftol=0.0, xtol=0.0)  # every iteration, every row
    per_iteration = 2 * q0.shape[1] + 1  # each trajectory and its perturbed copies, then its trial step
    assert len(batches) < 1 + 2 * estimate.ITERATIONS  # the batch emptied before the cap
    assert sum(batches) < 8 * (1 + per_iteration * estimate.ITERATIONS)
    np.testing.assert_allclose(roll(q, v), roll(q_all, v_all), atol=1e-9)
    np.testing.assert_allclose(q, q_all, atol=1e-9)
    np.testing.assert_allclose(v, v_all, atol=1e-8)


def test_the_prefix_is_the_same_length_for_every_record_interval():
    assert estimate.prefix_records(0.01) == 50 and estimate.prefix_records(0.002) == 250
    assert estimate.prefix_records(1.0) == 2  # never fewer records than a fit needs
