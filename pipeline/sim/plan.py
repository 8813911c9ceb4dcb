"""What a dataset holds: its config, its splits, and each trajectory's initial state and controls.

``plan`` draws everything from the config's seed before anything is simulated, so a dataset is a
pure function of (model, config). The conservative protocol (``conservative_config``) is computed
from the model itself: free responses over about ``CONSERVATIVE_PERIODS`` of its slowest periods.
"""

from __future__ import annotations

import dataclasses
import json
import math

import mujoco
import numpy as np

from pipeline.options import option
from pipeline.sim import constraints
from pipeline.sim.excitation import EXCITATIONS, FREE_EXCITATIONS, Band, controls, initial_state
from pipeline.sim.mechanics import slowest_period
from pipeline.sim.models import Model

SPLITS = ("train", "val", "test", "test_ood")
NOISE_KEYS = ("q", "ctrl")  # what --noise gives a standard deviation for (pipeline.data.sensors)
CONSERVATIVE_PERIODS = 100  # energy conservation is judged after about this many slowest periods
CONSERVATIVE_TRAJECTORIES = 40  # each is long (100 periods), so fewer than the forced default
CONSERVATIVE_MIX = (("free", 0.5), ("free_velocity", 0.5))


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """How a ground-truth dataset is generated. Defaults make the default finger dataset.

    Every field but ``conservative`` is a flag of ``pipeline data`` (``pipeline.options``).
    """

    trajectories: int = option(200, help="in-distribution trajectories (train+val+test)")
    # Several slowest natural periods (~0.5 s for the finger) under slow controls.
    seconds: float = option(10.0, help="length of each trajectory (s)")
    record_every: int = option(10, help="simulation steps per recorded sample")  # 1 ms steps -> 100 Hz records
    seed: int = option(0, help="of the plan: initial states, excitations, splits")
    # Actuated kinds dominate because free responses of these damped joints die out within a few periods.
    mix: tuple[tuple[str, float], ...] = option(
        (("free", 0.1), ("free_velocity", 0.1), ("noise", 0.4), ("chirp", 0.2), ("steps", 0.2)),
        help="excitation weights, e.g. free=0.1,free_velocity=0.1,noise=0.4,chirp=0.2,steps=0.2")
    split_fractions: tuple[float, float, float] = option((0.7, 0.15, 0.15), help="train,val,test fractions",
                                                         flag="split")
    ood_fraction: float = option(0.15, help="test_ood trajectories as a fraction of --trajectories")
    # test_ood draws its initial amplitudes and control bands from beyond the in-distribution ones.
    train_amplitude: tuple[float, float] = option((0.0, 0.6), help="in-distribution initial amplitude lo,hi "
                                                                   "(fraction of each joint's half range)")
    train_band_hz: tuple[float, float] = option((0.2, 2.0), help="in-distribution control band lo,hi (Hz)")
    ood_amplitude: tuple[float, float] = option((0.6, 0.9), help="test_ood initial amplitude lo,hi")
    ood_band_hz: tuple[float, float] = option((2.0, 4.0), help="test_ood control band lo,hi (Hz)")
    threads: int = option(0, help="MuJoCo rollout threads (0: one per core)", flag="rollout-threads")
    # What a real finger's sensors give, stored beside the exact arrays (pipeline.data.sensors).
    noise: tuple[tuple[str, float], ...] = option(
        (), help="sensor noise, the standard deviation of each observed quantity: q=SIGMA (the joints' units) and "
                 "ctrl=SIGMA (the controls'); stores q_obs and ctrl_obs in every split (default: none)")
    encoder_resolution: float = option(0.0, help="the encoders' step: q_obs is rounded to its multiples (rad or m; "
                                                 "0: not quantised)")
    # Recorded so that the evaluation reads the protocol from the dataset rather than from a name;
    # set by ``pipeline data --conservative`` (``plan.conservative_config``).
    conservative: bool = option(False, help="the conservative protocol: the model's conservative variant "
                                            "(no damping, equalities or limits) under free responses only",
                                cli=False)

    def __post_init__(self) -> None:
        _positive("trajectories", self.trajectories)
        _positive("seconds", self.seconds)
        _positive("record_every", self.record_every)
        if self.threads < 0:
            raise ValueError(f"threads must be >= 0 (0 = all cores), got {self.threads}")
        if self.ood_fraction < 0:
            raise ValueError(f"ood_fraction must be >= 0, got {self.ood_fraction}")
        fr = self.split_fractions
        if len(fr) != 3 or min(fr) < 0 or abs(sum(fr) - 1) > 1e-9 or fr[0] == 0:
            raise ValueError(f"split_fractions must be 3 non-negative numbers summing to 1 with train > 0, got {fr}")
        kinds = [k for k, _ in self.mix]
        unknown = sorted(set(kinds) - set(EXCITATIONS))
        if unknown:
            raise ValueError(f"unknown excitation kinds {unknown}: expected some of {EXCITATIONS}")
        if self.trajectories - round(fr[1] * self.trajectories) - round(fr[2] * self.trajectories) < 1:
            raise ValueError(f"the train split would be empty: {self.trajectories} trajectories with split "
                             f"fractions {fr}")
        if any(w < 0 for _, w in self.mix) or sum(w for _, w in self.mix) <= 0:
            raise ValueError(f"mix weights must be non-negative with a positive sum, got {self.mix}")
        forced = sorted(k for k, w in self.mix if w > 0 and k not in FREE_EXCITATIONS)
        if self.conservative and forced:
            raise ValueError(f"the conservative protocol takes free responses only ({', '.join(FREE_EXCITATIONS)}), "
                             f"got {forced} in the mix")
        noise_keys = [k for k, _ in self.noise]
        if set(noise_keys) - set(NOISE_KEYS) or len(set(noise_keys)) != len(noise_keys):
            raise ValueError(f"noise takes q=SIGMA and ctrl=SIGMA, each at most once, got {dict(self.noise)}")
        if any(not (math.isfinite(sigma) and sigma >= 0) for _, sigma in self.noise):
            raise ValueError(f"noise standard deviations must be finite and >= 0, got {dict(self.noise)}")
        if not (math.isfinite(self.encoder_resolution) and self.encoder_resolution >= 0):
            raise ValueError(f"encoder_resolution must be finite and >= 0 (0: not quantised), got "
                             f"{self.encoder_resolution}")
        for name in ("train_amplitude", "ood_amplitude", "train_band_hz", "ood_band_hz"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                raise ValueError(f"{name} must be (lo, hi) with 0 <= lo <= hi, got {(lo, hi)}")

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> DataConfig:
        raw = json.loads(text)
        raw["mix"] = tuple((k, w) for k, w in raw["mix"])
        raw["noise"] = tuple((k, w) for k, w in raw.get("noise", ()))
        for key in ("split_fractions", "train_amplitude", "train_band_hz", "ood_amplitude", "ood_band_hz"):
            raw[key] = tuple(raw[key])
        return cls(**raw)


def _positive(name: str, value: float) -> None:
    if not value > 0:
        raise ValueError(f"{name} must be positive, got {value}")


def conservative_seconds(mj: mujoco.MjModel) -> float:
    """``CONSERVATIVE_PERIODS`` slowest natural periods of ``mj`` (s), rounded up to two significant digits.

    The joint's period is 3.99 s (400 s), the finger's without its equality 0.49 s (50 s).
    """
    raw = CONSERVATIVE_PERIODS * slowest_period(mj)
    unit = 10.0 ** (math.floor(math.log10(raw)) - 1)
    return float(math.ceil(raw / unit) * unit)


def conservative_config(mj: mujoco.MjModel, **overrides) -> DataConfig:
    """The conservative protocol for a model's conservative variant ``mj``, with ``overrides``.

    Free responses from rest and with velocity (``CONSERVATIVE_MIX``), ``CONSERVATIVE_TRAJECTORIES``
    of them, each ``conservative_seconds(mj)`` long; the same for every MJCF.

    Raises:
        ValueError: a model without a natural period (no restoring force), or a forced mix.
    """
    base = dict(trajectories=CONSERVATIVE_TRAJECTORIES, seconds=conservative_seconds(mj), mix=CONSERVATIVE_MIX)
    return DataConfig(**{**base, **overrides, "conservative": True})


@dataclasses.dataclass(frozen=True)
class Plan:
    """What each trajectory of each split starts from and is driven by."""

    qpos0: dict[str, np.ndarray]
    qvel0: dict[str, np.ndarray]
    ctrl: dict[str, np.ndarray]
    excitation: dict[str, list[dict]]


def _kinds(mix: tuple[tuple[str, float], ...], n: int, rng: np.random.Generator) -> list[str]:
    """Exactly proportional kind counts (largest remainder), in random order."""
    names = [k for k, _ in mix]
    weights = np.array([w for _, w in mix], dtype=float)
    exact = weights / weights.sum() * n
    counts = np.floor(exact).astype(int)
    for i in np.argsort(-(exact - counts))[: n - counts.sum()]:
        counts[i] += 1
    kinds = [name for name, c in zip(names, counts, strict=True) for _ in range(c)]
    return [kinds[i] for i in rng.permutation(n)]


def split_sizes(cfg: DataConfig) -> dict[str, int]:
    n = cfg.trajectories
    n_val = round(cfg.split_fractions[1] * n)
    n_test = round(cfg.split_fractions[2] * n)
    return {"train": n - n_val - n_test, "val": n_val, "test": n_test, "test_ood": round(cfg.ood_fraction * n)}


def records(cfg: DataConfig, mj: mujoco.MjModel) -> int:
    """Recorded samples per trajectory, the initial one included."""
    return int(round(cfg.seconds / (mj.opt.timestep * cfg.record_every))) + 1


def plan(model: Model, cfg: DataConfig) -> Plan:
    """Draws every trajectory's initial state and controls from ``cfg.seed``.

    Each trajectory has its own generator spawned from the seed, so a trajectory's draw does not
    depend on how many others there are or on the thread count.
    """
    mj = model.mj
    red = constraints.reduction(mj)
    sizes = split_sizes(cfg)
    T = records(cfg, mj)
    if T < 2:
        raise ValueError(f"seconds must cover at least one record interval ({mj.opt.timestep * cfg.record_every:g} s), "
                         f"got {cfg.seconds:g}")
    dt = mj.opt.timestep * cfg.record_every
    root = np.random.default_rng(cfg.seed)
    children = np.random.SeedSequence(cfg.seed).spawn(sum(sizes.values()))
    project = lambda q, v: constraints.project(mj, red, q, v)  # noqa: E731
    in_dist = _kinds(cfg.mix, cfg.trajectories, root)
    ood = _kinds(cfg.mix, sizes["test_ood"], root)
    kinds = {"train": in_dist[: sizes["train"]], "val": in_dist[sizes["train"] : sizes["train"] + sizes["val"]],
             "test": in_dist[sizes["train"] + sizes["val"] :], "test_ood": ood}
    bands = {s: Band(cfg.train_amplitude, cfg.train_band_hz) for s in ("train", "val", "test")}
    bands["test_ood"] = Band(cfg.ood_amplitude, cfg.ood_band_hz)
    qpos0, qvel0, ctrl, excitation = {}, {}, {}, {}
    k = 0
    for split in SPLITS:
        qs, vs, us, ex = [], [], [], []
        for kind in kinds[split]:
            rng = np.random.default_rng(children[k])
            k += 1
            band = bands[split]
            amplitude = rng.uniform(*band.amplitude)
            q, v = initial_state(mj, rng, red.independent, amplitude=amplitude,
                                 with_velocity=kind == "free_velocity", project=project)
            u, params = controls(mj, rng, kind, T, dt, band)
            params["amplitude"] = amplitude
            qs.append(q), vs.append(v), us.append(u), ex.append(params)
        qpos0[split] = np.array(qs).reshape(len(qs), mj.nq)
        qvel0[split] = np.array(vs).reshape(len(vs), mj.nv)
        ctrl[split] = np.array(us).reshape(len(us), T, mj.nu)
        excitation[split] = ex
    return Plan(qpos0=qpos0, qvel0=qvel0, ctrl=ctrl, excitation=excitation)


def present_splits(p: Plan) -> list[str]:
    return [s for s in SPLITS if len(p.qpos0[s])]
