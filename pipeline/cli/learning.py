"""The ``train`` stage: its flags are the fields of every registered kind's config class (``Kind.options``:
``TrainConfig``'s, ``SysidConfig``'s, ...), so every option reaches the run. Each kind takes the options it
has; one it does not is refused, naming the kinds that take it."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from pipeline.cli.common import UsageError, add_fields, given, kinds
from pipeline.records.run import Epoch
from pipeline.runs.options import OBSERVED
from pipeline.training.config import AUTO, PRESETS


def _option_classes() -> dict[type, list[str]]:
    """Each registered kind's config class, with the kinds that take it, in the registry's order."""
    from pipeline.kinds import REGISTRY

    out: dict[type, list[str]] = {}
    for name, kind in REGISTRY.items():
        out.setdefault(kind.options, []).append(name)
    return out


def _train(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from pipeline.kinds import REGISTRY

    chosen = args.learner
    if (args.out is None) == (args.runs is None):
        raise UsageError("give --out RUN_FOLDER (one learner) or --runs FOLDER (a run per learner in "
                         "FOLDER/<learner>)")
    if args.out is not None and len(chosen) != 1:
        raise UsageError(f"--out is one run's folder: give one learner, or --runs for {len(chosen)}")
    options = {k: v for cls in _option_classes() for k, v in given(args, cls).items()}
    options = _observations(args.data, options)
    try:
        REGISTRY.check_options(chosen, options)
    except ValueError as err:
        raise UsageError(str(err)) from None
    exporting = [k for k in chosen if REGISTRY[k].mjcf_file is None]
    if args.export_mjcf is not None and (exporting or len(chosen) != 1):
        fitters = ", ".join(REGISTRY.where(lambda k: k.mjcf_file is not None))
        raise UsageError(f"--export-mjcf writes the MJCF one run fits: train one of {fitters}, not "
                         f"{','.join(chosen)}")
    takers = [k for k in chosen if REGISTRY[k].takes_prior]
    if "prior" in options and len(takers) > 1:
        raise UsageError(f"--prior is the MJCF that {' and '.join(takers)} each start from: train them one by one")
    configs = [(REGISTRY[k], REGISTRY[k].configure(options, preset=args.preset)) for k in chosen]  # all checked first
    for kind, cfg in configs:
        out = args.out if args.out is not None else args.runs / kind.name
        if getattr(cfg, "chosen_defaults", None):
            print(f"{kind.name}: {cfg.chosen_defaults}", flush=True)
        if getattr(cfg, "lr", None) == AUTO:
            print(f"{kind.name}: --lr auto: choosing the learning rate on val first (docs/training.md)", flush=True)
        with tqdm(total=getattr(cfg, "epochs", None), desc=f"train {kind.name}", unit="epoch", disable=args.quiet,
                  leave=False) as bar:
            def show(record: Epoch, bar: tqdm = bar) -> None:
                bar.update(1)
                if record.val_loss is not None:
                    bar.set_postfix(loss=f"{record.train_loss:.3g}", val=f"{record.val_loss:.3g}",
                                    val_rmse=f"{record.val_rollout_rmse:.3g}")

            run = kind.train(cfg, args.data, out, resume=args.resume, progress=show)
        print(f"{kind.summary(run)} -> {out}", flush=True)
        if args.export_mjcf is not None:
            from pipeline.files import atomic_write_text

            atomic_write_text(args.export_mjcf, (out / kind.mjcf_file).read_text())
            print(f"wrote {args.export_mjcf}: the prior with every fitted value and its interval noted", flush=True)
    return 0


def _observations(data: Path, options: dict) -> dict:
    """A file of recorded logs (``truth: none``) trains from its observations: ``--observations q`` is implied,
    and exact labels, which it does not have, are refused in one line."""
    from pipeline.data.dataset import Dataset

    with Dataset(data) as ds:
        if not ds.observation_only:
            return options
    if options.get("observations", OBSERVED) != OBSERVED:
        raise UsageError(f"{data} holds recorded logs, no simulator truth: it trains from the observed angles "
                         f"(--observations q, implied), not --observations {options['observations']}")
    return {**options, "observations": OBSERVED}


def add_train(sub: argparse._SubParsersAction) -> None:
    from pipeline.kinds import REGISTRY

    p = sub.add_parser("train", help="train learners on a dataset")
    p.add_argument("--data", required=True, type=Path, help="HDF5 dataset from the data stage")
    p.add_argument("--learner", required=True, type=kinds,
                   help=f"learner kind(s), comma-separated, among {', '.join(REGISTRY)}")
    p.add_argument("--out", type=Path, help="the run folder (one learner)")
    p.add_argument("--runs", type=Path, help="a folder for one run per learner, RUNS/<learner>; the runs share one "
                                             "process and are the same as run one by one")
    p.add_argument("--preset", choices=sorted(PRESETS), help="paper: section IV-A exactly (recorded in run.json)")
    p.add_argument("--resume", action="store_true", help="continue from the run folder's last.pt")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    fitters = ", ".join(REGISTRY.where(lambda k: k.mjcf_file is not None))
    p.add_argument("--export-mjcf", type=Path, help=f"{fitters}: also write the fitted MJCF here (the run folder "
                                                    f"holds it too): the prior's text, layout and comments, with "
                                                    f"every fitted value written in and noted with its interval")
    declared: set[str] = set()  # a field two config classes share is one flag, the first class's
    for cls, names in _option_classes().items():
        add_fields(p, cls, skip=declared, group=f"options of {', '.join(names)} (each recorded in run.json)")
        declared |= {f.name for f in dataclasses.fields(cls) if f.metadata.get("cli")}
    p.set_defaults(run=_train)
