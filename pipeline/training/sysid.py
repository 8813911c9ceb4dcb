"""The white-box rung: a prior MJCF's parameters fitted to observed joint angles with ``mujoco.sysid``.

``fit`` starts from the prior's own values and fits every joint's stiffness, damping, armature and
dry friction, the coupling tendons' stiffness and damping and the actuators' gains (each where the
prior has it) to the observed q of a dataset's trajectories under their recorded controls:
``mujoco.sysid``'s parameters, bounds, Gauss-Newton (``optimize``) and intervals
(``calculate_intervals``) on an output-error residual.
Each trajectory's initial state is a parameter beside the model's, started from an estimate from
its first observed records (``sensors.estimate_state``): no derivative of the noisy q is trusted,
and the exact state is never read. The fit comes back as MJCF text, so that its rollouts are
MuJoCo's own, with a 95 % interval per parameter and flags on those the data does not identify. A
joint that follows another through an equality, and a coupling within such a pair, are held at the
prior: they act through one combination with the leader's parameters, which absorb it.

What the prior lacks but the user knows is there is declared by name and fitted beside the rest
(``SysidConfig``'s extras), each checked against the prior's structure before anything is read:
``slack`` on a spatial tendon without a spring (a spring deadband, ``springlength="lo hi"``, and its
stiffness), ``friction`` at a joint without it (``frictionloss``), ``transmission`` on an actuator (its
gear as an efficiency of the prior's, at most 1). A term the prior lacks and nobody declared is held
at zero.

Pitfalls this avoids: an ``MjSpec`` joint's and tendon's stiffness and damping are 3-vectors (the
first entry is written), a tendon's springlength a 2-vector (lo, hi); the residual's rollouts hold each
recorded control to the next record (``simulate.rollout_records``, as the data was made), where
``mujoco.sysid``'s own would interpolate them linearly; q is compared as the state itself, not as a
``<jointpos>`` sensor, which comes a step late.
"""

from __future__ import annotations

import dataclasses
import re
import time

import mujoco
import numpy as np

from pipeline.data import sensors
from pipeline.data.dataset import Dataset, DatasetError
from pipeline.data.schema import CTRL_OBS, Q_OBS
from pipeline.records.run import FittedParameter, HeldParameter
from pipeline.runs.prior import Prior, from_text
from pipeline.sim import constraints, simulate
from pipeline.sim.models import actuator_names, joint_names
from pipeline.training.sysid_config import EXTRAS, SysidConfig  # noqa: F401  (the fit's API, re-exported)
from pipeline.training.sysid_parameters import (  # noqa: F401  (the fit's API, re-exported)
    ParameterSpec,
    check_extras,
    fitted,
    sysid_parameters,
    tendon_lengths,
    write_value,
)

# Flags on a fitted parameter that the data does not identify (mujoco.sysid's intervals).
AT_BOUND, WIDE, CORRELATED = "at_bound", "wide", "correlated"
WIDE_FRACTION = 0.5  # an interval over half the value
CONVERGED = ("norm(dx) < tol.", "norm(gradient) < tol.")  # mujoco.minimize's statuses of a converged fit
CORRELATION = 0.95  # |correlation| with another parameter above this


@dataclasses.dataclass(frozen=True)
class SysidFit:
    xml: str  # the prior with the fitted values: its rollouts are MuJoCo's own
    parameters: tuple[FittedParameter, ...]
    held: tuple[HeldParameter, ...]
    trajectories: int
    observations: str
    max_iters: int
    seconds: float
    rms_residual: float  # rad: the fitted model's q against the observed q, over every fitted record
    iterations: int = 0
    status: str = ""  # the solver's own words: "norm(dx) < tol.", "maximum iterations reached.", ...
    objective: tuple[float, ...] = ()  # the objective at each iteration's start

    @property
    def converged(self) -> bool:
        """Stopped by a tolerance, not by the iteration budget, a failed factorisation or no improvement."""
        return self.status in CONVERGED



@dataclasses.dataclass(frozen=True)
class _Observed:
    q: np.ndarray  # (N, T, nq) the observed (or exact) q
    ctrl: np.ndarray  # (N, T, nu) the observed (or exact) controls, each held to the next record
    dt: float
    record_every: int


def _observed(ds: Dataset, cfg: SysidConfig, mj: mujoco.MjModel) -> _Observed:
    key, u_key = (Q_OBS, CTRL_OBS) if cfg.observed else ("q", "ctrl")
    if key not in ds.arrays_in[cfg.split]:
        raise DatasetError(f"{ds.path} has no observations ({key}): make it with pipeline data --noise q=SIGMA")
    n = min(cfg.trajectories, ds.trajectories(cfg.split))
    a = ds.read(cfg.split, [key, u_key], trajectories=slice(0, n))
    if list(ds.attrs["joint_names"]) != joint_names(mj) or list(ds.attrs["actuator_names"]) != actuator_names(mj):
        raise ValueError(f"the prior has joints {joint_names(mj)} and actuators {actuator_names(mj)}, {ds.path} "
                         f"{list(ds.attrs['joint_names'])} and {list(ds.attrs['actuator_names'])}")
    record_dt = mj.opt.timestep * int(ds.attrs["record_every"])
    if not np.isclose(record_dt, ds.dt, rtol=1e-9, atol=0):
        raise ValueError(f"the prior's timestep {mj.opt.timestep:g} s gives records every {record_dt:g} s, "
                         f"{ds.path}'s are {ds.dt:g} s apart")
    return _Observed(a[key], a[u_key], ds.dt, int(ds.attrs["record_every"]))


def _states(mj: mujoco.MjModel, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    qpos, qvel = constraints.project(mj, constraints.reduction(mj), qpos, qvel)
    return simulate.initial_states(mj, np.atleast_2d(qpos), np.atleast_2d(qvel))


class _OutputError:
    """mujoco.sysid's residual ``(x, params) -> ([residual], None, None)``: the observed q of every trajectory
    minus the model's, rolled out from its own fitted initial state (output error: the initial states are
    parameters beside the model's, so that no derivative of the noisy q is taken)."""

    def __init__(self, prior: Prior, specs: list[ParameterSpec], obs: _Observed, threads: int):
        self.prior_xml, self.specs, self.obs, self.threads = prior.xml, specs, obs, threads
        mj = prior.mj
        red = constraints.reduction(mj)
        self.ind_q, self.ind_v = mj.jnt_qposadr[red.independent], mj.jnt_dofadr[red.independent]
        self.qpos_at = slice(*simulate.state_layout(mj)["qpos"])

    def spec(self, values: np.ndarray) -> mujoco.MjSpec:
        """The prior with the model's parameters (the first ``len(specs)`` values) written in."""
        spec = mujoco.MjSpec.from_string(self.prior_xml)
        for p, v in zip(self.specs, values[:len(self.specs)], strict=True):
            write_value(spec, p, v)
        return spec

    def states(self, mj: mujoco.MjModel, values: np.ndarray) -> np.ndarray:
        n, k = len(self.obs.q), len(self.ind_q)
        x = values[len(self.specs):].reshape(n, 2 * k)
        qpos, qvel = np.tile(mj.qpos0, (n, 1)), np.zeros((n, mj.nv))
        qpos[:, self.ind_q], qvel[:, self.ind_v] = x[:, :k], x[:, k:]
        return _states(mj, qpos, qvel)

    def predict(self, values: np.ndarray) -> np.ndarray:
        """(N, T, nq) q of every trajectory under the model and initial states ``values`` gives."""
        mj = self.spec(values).compile()
        q = simulate.rollout_records(mj, self.states(mj, values), self.obs.ctrl, self.obs.record_every,
                                     threads=self.threads)
        return q[..., self.qpos_at]

    def __call__(self, x: np.ndarray, params) -> tuple[list[np.ndarray], None, None]:
        columns = x[:, None] if x.ndim == 1 else x
        out = np.stack([(self.predict(c) - self.obs.q).ravel() for c in columns.T], axis=1)
        return [out[:, 0] if x.ndim == 1 else out], None, None


def flags(values: np.ndarray, lo: np.ndarray, hi: np.ndarray, intervals: np.ndarray,
          covariance: np.ndarray, names: list[str]) -> list[tuple[tuple[str, ...], tuple[str, ...]]]:
    """Per parameter, (its flags, the parameters it is strongly correlated with): at a bound, an interval
    over ``WIDE_FRACTION`` of its value, or |correlation| above ``CORRELATION`` with another."""
    span = hi - lo
    at_bound = (values - lo <= 1e-3 * span) | (hi - values <= 1e-3 * span)
    with np.errstate(divide="ignore", invalid="ignore"):
        wide = ~(intervals <= WIDE_FRACTION * np.abs(values))
        scale = np.sqrt(np.diag(covariance))
        corr = covariance / np.outer(scale, scale)
    out = []
    for k in range(len(values)):
        partners = tuple(names[j] for j in range(len(values))
                         if j != k and np.isfinite(corr[k, j]) and abs(corr[k, j]) > CORRELATION)
        marks = tuple(m for m, on in ((AT_BOUND, at_bound[k]), (WIDE, wide[k]), (CORRELATED, bool(partners))) if on)
        out.append((marks, partners))
    return out


def scaled_intervals(residuals: list[np.ndarray], jac: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(covariance, 95 % half-widths) of the parameters, ``mujoco.sysid.calculate_intervals`` computed in units of
    each parameter's own effect (the Jacobian's columns scaled to unit norm) and scaled back.

    ``calculate_intervals`` counts an eigenvalue of J^T J below 1e-15 of the largest as zero, and every parameter
    it touches as not identified: columns of very different scale (a tendon's stiffness in N/m beside an
    armature in kg m^2) reach that ratio without any parameter being unidentified. A parameter with no effect
    (a zero column) keeps its infinite interval.

    Args:
        residuals: the residual vectors at the optimum.
        jac: (n_residuals, n_params) the Jacobian there.
    """
    from mujoco import sysid

    scale = np.linalg.norm(jac, axis=0)
    scale[scale == 0] = 1.0
    covariance, intervals = sysid.calculate_intervals(residuals, jac / scale)
    return np.asarray(covariance) / np.outer(scale, scale), np.asarray(intervals) / scale


def fit(prior: Prior | str, data: Dataset, cfg: SysidConfig | None = None) -> SysidFit:
    """Fits the prior MJCF (a resolved ``Prior``, or MJCF text) to a dataset's observed q (``SysidConfig``).

    Raises:
        DatasetError: a dataset without the observations asked for.
        ValueError: a prior whose joints or actuators are not the dataset's, or a declared extra that does not
            fit the prior (``check_extras``).
    """
    cfg = SysidConfig() if cfg is None else cfg
    prior = from_text(prior) if isinstance(prior, str) else prior
    check_extras(prior.mj, cfg)  # before the data is read
    obs = _observed(data, cfg, prior.mj)
    spec = mujoco.MjSpec.from_string(prior.xml)
    specs, held = fitted(spec, cfg, obs.q, mj=prior.mj)
    residual = _OutputError(prior, specs, obs, cfg.rollout_threads)
    # Each start from its first observed records: the independent joints' q and q' (q's columns are qpos).
    estimates = [sensors.estimate_state(q[:cfg.window], obs.dt) for q in obs.q]
    starts = np.array([np.concatenate([q0[residual.ind_q], v0[residual.ind_v]]) for q0, v0 in estimates])
    solved = _optimize(sysid_parameters(specs, starts), residual, cfg.max_iters)
    values = solved.values
    residuals, _, _ = residual(values, solved.best)
    covariance, intervals = scaled_intervals(residuals, solved.jac)
    m = len(specs)
    covariance, intervals = covariance[:m, :m], intervals[:m]
    marks = flags(values[:m], np.array([p.lo for p in specs]), np.array([p.hi for p in specs]), intervals,
                  covariance, [p.name for p in specs])
    return SysidFit(
        xml=residual.spec(values).to_xml(),
        parameters=tuple(FittedParameter(p.name, p.element, p.of, p.attribute, p.prior, float(v), float(ci), f, w,
                                         p.entry)
                         for p, v, ci, (f, w) in zip(specs, values[:m], intervals, marks, strict=True)),
        held=tuple(held), trajectories=len(obs.q), observations=cfg.observations, max_iters=cfg.max_iters,
        seconds=solved.seconds, rms_residual=float(np.sqrt(np.mean(residuals[0] ** 2))), iterations=solved.iterations,
        status=solved.status, objective=solved.objective)


@dataclasses.dataclass(frozen=True)
class _Solved:
    best: object  # mujoco.sysid's ParameterDict at the optimum
    values: np.ndarray
    jac: np.ndarray
    seconds: float
    iterations: int
    status: str
    objective: tuple[float, ...]


def _optimize(params, residual: _OutputError, max_iters: int) -> _Solved:
    """``mujoco.sysid.optimize``'s Gauss-Newton from ``params``, with the iterations, status and objective it reports.

    Raises:
        RuntimeError: a solver that returns no Jacobian (the intervals need it).
    """
    import io

    from mujoco import sysid

    start, printed, trace = time.perf_counter(), io.StringIO(), []
    best, result = sysid.optimize(initial_params=params, residual_fn=residual, optimizer="mujoco", verbose=False,
                                  max_iters=max_iters, output=printed,  # the backend prints its summary there
                                  iter_callback=lambda log: trace.__setitem__(slice(None), list(log)))
    seconds = time.perf_counter() - start
    ended = re.search(r"Terminated after (\d+) iterations: (.*?) y:", printed.getvalue())
    if getattr(result, "jac", None) is None:  # the intervals need the Jacobian at the optimum
        raise RuntimeError("mujoco.sysid.optimize returned no Jacobian: no intervals can be computed")
    iterations, status = (int(ended.group(1)), ended.group(2)) if ended else (len(trace), "unknown")
    return _Solved(best=best, values=best.as_vector(), jac=result.jac, seconds=seconds, iterations=iterations,
                   status=status,
                   objective=tuple(float(entry.objective) for entry in trace))
