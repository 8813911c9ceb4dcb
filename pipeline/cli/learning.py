"""The ``train`` stage: its flags are ``TrainConfig``'s fields, so every option reaches the run."""

from __future__ import annotations

import argparse
from pathlib import Path

from pipeline.cli.common import UsageError, add_fields, given, kinds
from pipeline.training import fitted
from pipeline.training.config import KINDS, PRESETS, TrainConfig
from pipeline.training.sysid import SysidConfig


def _train(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from pipeline.training import train

    chosen = args.learner
    if args.physical:  # the older spelling of --learner physical
        if chosen not in (["structured"], ["physical"]):
            raise UsageError(f"--physical is the older spelling of --learner physical, not for {','.join(chosen)}")
        chosen = ["physical"]
    if (args.out is None) == (args.runs is None):
        raise UsageError("give --out RUN_FOLDER (one learner) or --runs FOLDER (a run per learner in "
                         "FOLDER/<learner>)")
    if args.out is not None and len(chosen) != 1:
        raise UsageError(f"--out is one run's folder: give one learner, or --runs for {len(chosen)}")
    overrides = given(args, TrainConfig)
    prior = overrides.pop("prior", None) if fitted.KIND in chosen else overrides.get("prior")
    if fitted.KIND in chosen and prior is not None and len(chosen) > 1:
        raise UsageError("--prior with --learner sysid is the MJCF it fits: give sysid alone, then the residual with "
                         "--prior RUNS/sysid")
    sysid_cfg = SysidConfig(**given(args, SysidConfig), **{k: overrides[k] for k in ("observations", "threads")
                                                            if k in overrides})
    torch_kinds = [k for k in chosen if k != fitted.KIND]
    configs = [train.config(kind, preset=args.preset, **overrides) for kind in torch_kinds]  # every one checked first
    if fitted.KIND in chosen:
        out = args.out if args.out is not None else args.runs / fitted.KIND
        run = fitted.train_sysid(sysid_cfg, args.data, out, prior=None if prior is None else Path(prior),
                                 val_trajectories=overrides.get("val_trajectories", TrainConfig.val_trajectories),
                                 val_horizon_s=overrides.get("val_horizon_s", TrainConfig.val_horizon_s))
        print(f"{fitted.KIND}: {run['stopped']} in {run['seconds']:.0f} s; residual {run['fit']['rms_residual']:.3g} "
              f"rad, val {run['train_config']['val_horizon_s']:g} s rollout RMSE "
              f"{run['best']['val_rollout_rmse']:.3g} rad -> {out}", flush=True)
    for cfg in configs:
        out = args.out if args.out is not None else args.runs / cfg.kind
        with tqdm(total=cfg.epochs, desc=f"train {cfg.kind}", unit="epoch", disable=args.quiet, leave=False) as bar:
            def show(record: dict, bar: tqdm = bar) -> None:
                bar.update(1)
                if "val_loss" in record:
                    bar.set_postfix(loss=f"{record['train_loss']:.3g}", val=f"{record['val_loss']:.3g}",
                                    val_rmse=f"{record['val_rollout_rmse']:.3g}")

            run = train.train(cfg, args.data, out, resume=args.resume, progress=show)
        if run.get("start", {}).get("reason"):
            print(f"{cfg.kind}: {run['start']['reason']}", flush=True)
        best = run["best"]
        print(f"{cfg.kind}: {run['stopped']} after {run['seconds']:.0f} s; best epoch {best['epoch']}, "
              f"val {cfg.val_horizon_s:g} s rollout RMSE {best['val_rollout_rmse']:.3g} rad -> {out}", flush=True)
    return 0


def add_train(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train learners on a dataset")
    p.add_argument("--data", required=True, type=Path, help="HDF5 dataset from the data stage")
    p.add_argument("--learner", "--model", dest="learner", required=True, type=kinds,
                   help=f"learner kind(s), comma-separated, among {', '.join((*KINDS, fitted.KIND))}")
    p.add_argument("--out", type=Path, help="the run folder (one learner)")
    p.add_argument("--runs", type=Path, help="a folder for one run per learner, RUNS/<learner>; the runs share one "
                                             "process and are the same as run one by one")
    p.add_argument("--preset", choices=sorted(PRESETS), help="paper: section IV-A exactly (recorded in run.json)")
    p.add_argument("--physical", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--resume", action="store_true", help="continue from the run folder's last.pt")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_fields(p, TrainConfig, group="training options (each recorded in run.json)")
    add_fields(p, SysidConfig, group="the sysid learner's options (each recorded in run.json)")
    p.set_defaults(run=_train)
