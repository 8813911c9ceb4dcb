"""Training every learner on the HDF5 ground truth, with one shared loop.

The loop is the same for every kind; only the one-sample objective differs: ``nn`` matches the
next recorded state (paper eq. 7), every other kind matches the recorded derivatives (eq. 11 and
its analogue). An optional multi-step rollout loss (integrate k record steps, match the recorded
states) is added for all kinds alike, so every comparison is one flag.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline import learners
from pipeline.dataset import Dataset, DatasetError, sha256
from pipeline.files import atomic_path, atomic_write_text
from pipeline.models import couplings as model_couplings
from pipeline.models import joint_names

KINDS = tuple(learners.LEARNERS)
LOSSES = ("auto", "derivative", "next_state")
COORDINATES = ("auto", "independent", "full")
CHECKPOINT = "checkpoint.pt"  # best weights, for evaluation and replay
LAST = "last.pt"  # everything needed to resume
RUN_JSON = "run.json"  # config, provenance, history, metrics


class TrainingError(RuntimeError):
    """Training stopped: divergence or an injected failure (the last good checkpoint is kept)."""


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One training run. Defaults are this project's; ``PRESETS['paper']`` is section IV-A."""

    kind: str = "structured"
    epochs: int = 30  # early stopping usually ends sooner
    steps_per_epoch: int = 100  # optimiser steps per epoch (0: one pass over every training sample);
    # 100 Hz records are highly redundant, so random minibatches beat full passes per second of CPU
    batch_size: int = 512  # minibatches: full-batch training of strongly actuated data diverges in rollout
    # Adam, cosine-decayed to lr_final. None picks by kind, as measured on the default data: 3e-3 for
    # nn and node; 1e-2 for the neural Hamiltonian models, whose fields are gradients of one energy
    # and learn slowly (joint phnn, 1 s val rollout: 0.011 rad at 3e-3, 0.0025 at 1e-2); 3e-2 for the
    # physical model, whose few log-parameters (J, K, B, k, b) must travel decades.
    lr: float | None = None
    lr_final: float = 1e-4
    weight_decay: float = 0.0  # the paper's 1e-4 only in its preset: it biases J, K, B estimates
    hidden: tuple[int, ...] = (128, 128)  # the same for every kind: structures are compared, not capacities
    activation: str = "tanh"
    loss: str = "auto"  # auto: next_state for nn, derivative for the others
    # Multi-step loss over k records (0: off). Off by default: on the default finger data it cost 3x
    # the time and did not improve 1 s or 5 s rollouts of node (0.0143 vs 0.0125 rad, 30 epochs);
    # --rollout-steps 8 turns it on for every kind alike.
    rollout_steps: int = 0
    rollout_weight: float = 1.0
    rollout_batch: int = 128  # windows per rollout-loss step (Python overhead, not batch size, dominates)
    rollout_every: int = 4  # add the rollout loss every this many steps: it costs ~10 one-sample steps
    coordinates: str = "auto"  # auto: independent coordinates where the model has joint equalities
    physical: bool = False  # structured only: trainable J, K, B, k_ij, b_ij (paper section III-B)
    integrator: str = "rk4"
    grad_clip: float = 10.0  # a single bad window must not throw the weights far
    patience: int = 8  # epochs without a better validation rollout before stopping
    val_horizon_s: float = 1.0  # validation rollout horizon that selects the best checkpoint
    val_trajectories: int = 16  # validation rollouts per epoch (the first of the val split)
    val_every: int = 1  # validate (and maybe checkpoint) every this many epochs, and after the last
    paper_table: bool = False  # train on the dataset's (750, 4) paper table instead of the train split
    seed: int = 0
    device: str = "cpu"
    dtype: str = "float32"
    divergence_factor: float = 1e4  # a loss this many times the first epoch's means divergence

    def __post_init__(self) -> None:
        if self.lr is None:
            lr = 3e-2 if self.physical else 1e-2 if self.kind in ("hnn", "phnn", "structured") else 3e-3
            object.__setattr__(self, "lr", lr)
        if self.kind not in KINDS:
            raise ValueError(f"unknown model {self.kind!r}: expected one of {KINDS}")
        if self.loss not in LOSSES:
            raise ValueError(f"unknown loss {self.loss!r}: expected one of {LOSSES}")
        if self.coordinates not in COORDINATES:
            raise ValueError(f"unknown coordinates {self.coordinates!r}: expected one of {COORDINATES}")
        if self.loss == "derivative" and self.kind == "nn":
            raise ValueError("nn has no vector field: it trains on next states (--loss next_state)")
        if self.physical and self.kind != "structured":
            raise ValueError(f"--physical is for the structured model only, got {self.kind!r}")
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"dtype must be float32 or float64, got {self.dtype!r}")
        for name in ("epochs", "batch_size", "rollout_batch", "rollout_every", "val_trajectories", "patience",
                     "val_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("lr", "val_horizon_s", "grad_clip", "divergence_factor"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if min(self.rollout_steps, self.rollout_weight, self.weight_decay, self.lr_final, self.steps_per_epoch) < 0:
            raise ValueError("rollout_steps, rollout_weight, weight_decay, lr_final and steps_per_epoch must be >= 0")

    @property
    def objective(self) -> str:
        if self.loss != "auto":
            return self.loss
        return "next_state" if self.kind == "nn" else "derivative"

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["hidden"] = list(self.hidden)
        return out

    @classmethod
    def from_dict(cls, raw: dict[str, Any]) -> TrainConfig:
        raw = dict(raw)
        raw["hidden"] = tuple(raw["hidden"])
        return cls(**raw)


# The paper's section IV-A: tanh MLPs, Adam, lr 1e-3, decay 1e-4, 300 epochs, batch 750, trained on
# the 750-row [q, p, q', p'] table, one-sample objectives only, no early stopping.
PRESETS: dict[str, dict[str, Any]] = {
    "paper": dict(epochs=300, steps_per_epoch=0, batch_size=750, lr=1e-3, lr_final=1e-3, weight_decay=1e-4,
                  activation="tanh",
                  rollout_steps=0, paper_table=True, patience=10**6, grad_clip=1e6, val_every=10),
}


# ----------------------------------------------------------------------------- data


@dataclasses.dataclass(frozen=True)
class Trajectories:
    """One split as tensors: states x = (q, p), their rates, controls; each (N, T, dim)."""

    x: torch.Tensor
    xdot: torch.Tensor
    u: torch.Tensor

    @property
    def n(self) -> int:
        return self.x.shape[-1] // 2


def coordinate_keys(ds: Dataset, coordinates: str) -> tuple[str, str, str, str]:
    """Dataset arrays for (q, p, q', p') in the requested coordinates."""
    reduced = "p_ind" in ds.arrays_in[ds.splits[0]]
    if coordinates == "independent" and not reduced:
        raise DatasetError(f"{ds.path} has no independent coordinates (no joint equality): use --coordinates full")
    if coordinates == "independent" or (coordinates == "auto" and reduced):
        return "q_ind", "p_ind", "qdot_ind", "pdot_ind"
    return "q", "p", "qdot", "pdot"


def load_split(ds: Dataset, split: str, keys: tuple[str, str, str, str], dtype: torch.dtype,
               device: str, trajectories: slice | None = None) -> Trajectories:
    a = ds.read(split, [*keys, "ctrl"], trajectories=trajectories)
    q, p, qd, pd = (torch.as_tensor(a[k], dtype=dtype, device=device) for k in keys)
    u = torch.as_tensor(a["ctrl"], dtype=dtype, device=device)
    return Trajectories(x=torch.cat([q, p], -1), xdot=torch.cat([qd, pd], -1), u=u)


def paper_split(ds: Dataset, dtype: torch.dtype, device: str) -> Trajectories:
    """The (750, 4) [q, p, q', p'] table as one trajectory with zero control."""
    if not ds.has("paper_table"):
        raise DatasetError(f"{ds.path} has no paper_table (only single-joint datasets do)")
    table = torch.as_tensor(ds.root("paper_table"), dtype=dtype, device=device)
    m = len(ds.attrs["actuator_names"])
    return Trajectories(x=table[None, :, :2], xdot=table[None, :, 2:], u=table.new_zeros(1, len(table), m))


# ----------------------------------------------------------------------------- model


def learner_config(cfg: TrainConfig, ds: Dataset, train: Trajectories) -> learners.LearnerConfig:
    """Architecture, scales (from the training split) and, for the physical model, its mechanism."""
    n, m = train.n, train.u.shape[-1]
    flat = lambda t: t.reshape(-1, t.shape[-1]).cpu().numpy()  # noqa: E731
    x, xd, u = flat(train.x), flat(train.xdot), flat(train.u)
    scales = learners.fit_scales(x[:, :n], x[:, n:], u, xd[:, :n], xd[:, n:], ds.dt)
    extra: dict[str, Any] = {}
    if cfg.physical:
        import mujoco

        mj = mujoco.MjModel.from_xml_string(ds.model_xml)
        names = joint_names(mj)
        pairs = tuple((names.index(c.joint_i), names.index(c.joint_j)) for c in model_couplings(mj))
        extra = dict(physical=True, couplings=pairs)
        if n != len(names):
            if not ds.has("constraint_matrix"):
                raise DatasetError(f"{ds.path}: the physical model needs an affine joint equality (constraint_matrix)")
            extra["constraint_matrix"] = ds.root("constraint_matrix").tolist()
    return learners.LearnerConfig(n=n, m=m, hidden=cfg.hidden, activation=cfg.activation, scales=scales,
                                  integrator=cfg.integrator, **extra)


def _dtype(name: str) -> torch.dtype:
    return {"float32": torch.float32, "float64": torch.float64}[name]


def _device(name: str) -> str:
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"--device {name}: no CUDA device is available here")
    return name


# ----------------------------------------------------------------------------- loop


def _objective(model: learners.Learner, cfg: TrainConfig, x, u, target, dt: float) -> torch.Tensor:
    if cfg.objective == "derivative":
        return learners.derivative_loss(model, x, u, target)
    return learners.next_state_loss(model, x, u, target, dt)


def _one_sample_batches(data: Trajectories, cfg: TrainConfig, gen: torch.Generator, steps: int = 0):
    """Shuffled minibatches of (x, u, target): ``steps`` of them, or one pass over all samples (0)."""
    N, T = data.x.shape[:2]
    idx_t = T - 1 if cfg.objective == "next_state" else T  # next-state pairs (t, t + 1)
    total = N * idx_t
    if steps:
        order = torch.randint(total, (steps * cfg.batch_size,), generator=gen).to(data.x.device)
    else:
        order = torch.randperm(total, generator=gen).to(data.x.device)
    for start in range(0, len(order), cfg.batch_size):
        sel = order[start : start + cfg.batch_size]
        b, t = sel // idx_t, sel % idx_t
        if cfg.objective == "next_state":
            yield data.x[b, t], data.u[b, t], data.x[b, t + 1]
        else:
            yield data.x[b, t], data.u[b, t], data.xdot[b, t]


def _windows(data: Trajectories, k: int, size: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Random windows: x_seq (size, k + 1, 2n), u_seq (size, k, m)."""
    N, T = data.x.shape[:2]
    b = torch.randint(N, (size,), generator=gen).to(data.x.device)
    t0 = torch.randint(T - k, (size,), generator=gen).to(data.x.device)
    steps = torch.arange(k + 1, device=data.x.device)
    t = t0[:, None] + steps[None]
    return data.x[b[:, None], t], data.u[b[:, None], t[:, :-1]]


def rollout_rmse(model: learners.Learner, data: Trajectories, dt: float, steps: int) -> float:
    """RMSE of q over ``steps`` records, rolled out from each trajectory's first state (rad)."""
    steps = min(steps, data.x.shape[1] - 1)
    with torch.no_grad():  # Hamiltonian fields enable grad locally
        pred = learners.rollout(model, data.x[:, 0], data.u[:, :steps], dt)
    err = (pred[:, 1:, : data.n] - data.x[:, 1 : steps + 1, : data.n]).detach()
    value = float(torch.sqrt((err**2).mean()))
    return value if math.isfinite(value) else float("inf")


VAL_LOSS_SAMPLES = 32768  # enough for a stable mean; a bigger validation split is sampled down to it


def _evaluate_loss(model, cfg: TrainConfig, data: Trajectories, dt: float) -> float:
    total, count = 0.0, 0
    gen = torch.Generator().manual_seed(0)  # the same samples every epoch
    batch = 4096
    samples = data.x.shape[0] * data.x.shape[1]
    steps = 0 if samples <= VAL_LOSS_SAMPLES else VAL_LOSS_SAMPLES // batch
    for x, u, target in _one_sample_batches(data, dataclasses.replace(cfg, batch_size=batch), gen, steps):
        with torch.no_grad():
            total += float(_objective(model, cfg, x, u, target, dt)) * len(x)
        count += len(x)
    return total / count


def _save(path: Path, payload: dict) -> None:
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


def load_checkpoint(path: Path) -> dict:
    """A checkpoint's payload, loaded with ``weights_only=True`` (tensors and plain containers only)."""
    if not Path(path).is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    return torch.load(path, map_location="cpu", weights_only=True)


def load_learner(
    run_dir: Path, *, device: str = "cpu", dtype: torch.dtype | None = None
) -> tuple[learners.Learner, dict]:
    """The best model of a run folder and its checkpoint metadata."""
    payload = load_checkpoint(Path(run_dir) / CHECKPOINT)
    lcfg = learners.LearnerConfig.from_dict(payload["learner_config"])
    tcfg = TrainConfig.from_dict(payload["train_config"])
    model = learners.build(tcfg.kind, lcfg, dtype=dtype or _dtype(tcfg.dtype), device=device)
    model.load_state_dict(payload["weights"])
    return model, payload


def check_compatible(payload: dict, ds: Dataset, keys: tuple[str, ...]) -> None:
    """Raises a one-line error when a checkpoint does not fit a dataset's dimensions."""
    lcfg = payload["learner_config"]
    q_dim = ds.read(ds.splits[0], [keys[0]], trajectories=slice(0, 1))[keys[0]].shape[-1]
    m = len(ds.attrs["actuator_names"])
    if (lcfg["n"], lcfg["m"]) != (q_dim, m):
        raise ValueError(
            f"checkpoint trained on {payload['dataset']['model_name']} (n={lcfg['n']}, m={lcfg['m']}) does not fit "
            f"{ds.path} ({ds.attrs['model_name']}: n={q_dim}, m={m})"
        )


def train(cfg: TrainConfig, data_path: Path, out_dir: Path, *, resume: bool = False,
          progress: Callable[[dict], None] | None = None, fail_at_step: int | None = None) -> dict:
    """Trains one model and writes its run folder.

    Args:
        cfg: the run's configuration.
        data_path: an HDF5 dataset from ``pipeline data``.
        out_dir: run folder (created); holds ``checkpoint.pt``, ``last.pt`` and ``run.json``.
        resume: continue from ``out_dir/last.pt`` (the config must be the same).
        progress: called after every epoch with the epoch's record.
        fail_at_step: test hook: replace the loss by NaN at this optimiser step.

    Returns:
        The run record (also in ``run.json``).

    Raises:
        TrainingError: divergence; the best checkpoint so far is kept.
        ValueError, DatasetError: bad inputs, before anything is written.
    """
    device, dtype = _device(cfg.device), _dtype(cfg.dtype)
    ds = Dataset(data_path)
    keys = coordinate_keys(ds, cfg.coordinates)
    out_dir = Path(out_dir)
    dt = ds.dt
    train_data = paper_split(ds, dtype, device) if cfg.paper_table else load_split(ds, "train", keys, dtype, device)
    val_data = load_split(ds, "val", keys, dtype, device, trajectories=slice(0, cfg.val_trajectories))
    if cfg.rollout_steps >= train_data.x.shape[1]:
        raise ValueError(f"rollout_steps {cfg.rollout_steps} must be shorter than a trajectory "
                         f"({train_data.x.shape[1]} records)")
    val_steps = max(1, round(cfg.val_horizon_s / dt))
    provenance = {"path": str(data_path), "sha256": sha256(Path(data_path)),
                  "schema_version": ds.attrs["schema_version"], "model_name": ds.attrs["model_name"],
                  "model_sha256": ds.attrs["model_sha256"], "coordinates": list(keys), "dt": dt}

    torch.manual_seed(cfg.seed)
    lcfg = learner_config(cfg, ds, train_data)
    model = learners.build(cfg.kind, lcfg, dtype=dtype, device=device)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    batches = cfg.steps_per_epoch or math.ceil(train_data.x.shape[0] * train_data.x.shape[1] / cfg.batch_size)
    total_steps = cfg.epochs * batches
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: (cfg.lr_final + (cfg.lr - cfg.lr_final) * 0.5 * (1 + math.cos(math.pi * min(s, total_steps)
                                                                                      / total_steps))) / cfg.lr)
    gen = torch.Generator().manual_seed(cfg.seed)
    history: list[dict] = []
    best = {"val_rollout_rmse": float("inf"), "epoch": -1}
    start_epoch, step = 0, 0
    out_dir.mkdir(parents=True, exist_ok=True)
    if not resume:
        # A fresh run into a used folder: the old record must not outlive the old weights.
        (out_dir / RUN_JSON).unlink(missing_ok=True)
    if resume:
        state = load_checkpoint(out_dir / LAST)
        check_compatible(state, ds, keys)
        if state["dataset"]["sha256"] != provenance["sha256"]:
            raise ValueError(f"cannot resume {out_dir}: it was trained on {state['dataset']['path']} "
                             f"(sha256 {state['dataset']['sha256'][:12]}), not on this dataset")
        if state["train_config"] != cfg.to_dict():
            raise ValueError(f"cannot resume {out_dir}: its config differs from this run's")
        model.load_state_dict(state["weights"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        gen.set_state(state["generator"])
        history, best = state["history"], state["best"]
        start_epoch, step = state["epoch"] + 1, state["step"]
        if state.get("finished") and (out_dir / RUN_JSON).is_file():
            return json.loads((out_dir / RUN_JSON).read_text())  # nothing left to do

    def payload(epoch: int, *, full: bool) -> dict:
        out = {"weights": model.state_dict(), "learner_config": lcfg.to_dict(), "train_config": cfg.to_dict(),
               "dataset": provenance, "epoch": epoch, "best": best}
        if full:
            out.update(optimizer=opt.state_dict(), scheduler=sched.state_dict(), generator=gen.get_state(),
                       history=history, step=step, finished=finished)
        return out

    finished = False

    first_loss = history[0]["train_loss"] if history else None
    stopped = "completed"
    t_start = time.perf_counter()
    for epoch in range(start_epoch, cfg.epochs):
        model.train()
        losses, roll_losses = [], []
        for x, u, target in _one_sample_batches(train_data, cfg, gen, cfg.steps_per_epoch):
            loss = _objective(model, cfg, x, u, target, dt)
            if cfg.rollout_steps and step % cfg.rollout_every == 0:
                xs, us = _windows(train_data, cfg.rollout_steps, cfg.rollout_batch, gen)
                roll = learners.rollout_loss(model, xs, us, dt)
                roll_losses.append(float(roll.detach()))
                loss = loss + cfg.rollout_weight * roll
            if fail_at_step is not None and step == fail_at_step:
                loss = loss * float("nan")
            value = float(loss.detach())
            if not math.isfinite(value) or (first_loss is not None and value > cfg.divergence_factor * first_loss):
                stopped = f"diverged at epoch {epoch} (loss {value:.3g})"
                break
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            opt.step()
            sched.step()
            step += 1
            losses.append(value)
        if stopped != "completed":
            break
        model.eval()
        record = {"epoch": epoch, "train_loss": float(np.mean(losses)), "seconds": time.perf_counter() - t_start,
                  "lr": sched.get_last_lr()[0]}
        if roll_losses:
            record["train_rollout_loss"] = float(np.mean(roll_losses))
        validate = (epoch + 1) % cfg.val_every == 0 or epoch + 1 == cfg.epochs
        if validate:
            record["val_loss"] = _evaluate_loss(model, cfg, val_data, dt)
            record["val_rollout_rmse"] = rollout_rmse(model, val_data, dt, val_steps)
        first_loss = first_loss if first_loss is not None else record["train_loss"]
        history.append(record)
        if validate and record["val_rollout_rmse"] < best["val_rollout_rmse"]:
            best = {"val_rollout_rmse": record["val_rollout_rmse"], "epoch": epoch, "val_loss": record["val_loss"]}
            _save(out_dir / CHECKPOINT, payload(epoch, full=False))
        _save(out_dir / LAST, payload(epoch, full=True))
        if progress is not None:
            progress(record)
        if epoch - best["epoch"] >= cfg.patience:
            stopped = f"early stop at epoch {epoch} (best epoch {best['epoch']})"
            break
    if history and not stopped.startswith("diverged"):
        finished = True  # completed or stopped early: a --resume has nothing left to do
        _save(out_dir / LAST, payload(history[-1]["epoch"], full=True))
    run = {"train_config": cfg.to_dict(), "learner_config": lcfg.to_dict(), "dataset": provenance,
           "history": history, "best": best, "stopped": stopped, "seconds": time.perf_counter() - t_start,
           "final": history[-1] if history else None}
    if cfg.physical and (out_dir / CHECKPOINT).exists():
        best_model, _ = load_learner(out_dir, device=device)
        run["identified"] = {k: v.detach().cpu().tolist() for k, v in best_model.physical_parameters().items()}
    atomic_write_text(out_dir / RUN_JSON, json.dumps(run, indent=1))
    if stopped.startswith("diverged"):
        kept = f"kept the checkpoint of epoch {best['epoch']}" if best["epoch"] >= 0 else "no checkpoint was written"
        raise TrainingError(f"training {cfg.kind} {stopped}: {kept} in {out_dir}")
    return run
