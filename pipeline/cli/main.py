"""The command line's entry point: the parser of every stage, exit statuses, and signals."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence

from pipeline import __version__
from pipeline.cli import benchmarks, data, evaluation, learning, replay
from pipeline.cli.common import UsageError

WALL_TIME_AFTER_S = 60.0  # a stage that runs longer says how long it took

DESCRIPTION = """\
MuJoCo ground truth for tendon-driven fingers and hands, learners trained on it (plain networks
and the Hamiltonian family), their evaluation against MuJoCo, and Rerun recordings of both.

The stages, in the order data flows:
  models     parameter tables of an MJCF model (any MJCF file works)
  data       simulate a dataset: tendon-finger data --model finger --out data/finger.h5
  import     a real finger's logs: tendon-finger import --model MY.xml --from LOGS.csv --out data/mine.h5
  check      validate a whole dataset file
  train      train learners: tendon-finger train --data data/finger.h5 --learner nn,physical --runs runs/finger
  evaluate   every run of a folder against MuJoCo: tendon-finger evaluate --runs runs/finger
  replay     a Rerun recording: tendon-finger replay --runs runs/finger --out finger.rrd
  benchmark  every learner under one protocol, several seeds

Run 'tendon-finger STAGE --help' for a stage's options."""

EPILOG = """\
exit status: 0 done; 1 a runtime error (a one-line 'error:' on stderr, nothing half-written);
2 a usage error (flags that do not parse or do not go together); 130 interrupted (Ctrl-C);
143 terminated (SIGTERM)."""

STAGES: list[Callable[[argparse._SubParsersAction], None]] = [
    data.add_models, data.add_data, data.add_import, data.add_check, data.add_upgrade, data.add_export,
    learning.add_train,
    evaluation.add_evaluate, evaluation.add_results, replay.add_replay, benchmarks.add_bench, benchmarks.add_profile,
    benchmarks.add_benchmark, benchmarks.add_sweep, benchmarks.add_ladder, benchmarks.add_scaling,
]

EXIT_RUNTIME, EXIT_USAGE, EXIT_INTERRUPTED, EXIT_TERMINATED = 1, 2, 130, 143


def build_parser(prog: str = "tendon-finger") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description=DESCRIPTION, epilog=EPILOG,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"tendon-finger {__version__}")
    sub = parser.add_subparsers(dest="stage", required=True, metavar="STAGE")
    for add in STAGES:
        add(sub)
    return parser


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the process is, so that every ``finally`` and atomic write cleans up."""


# SIGTERMs this process's main() received: a library may turn the Terminated raised in its blocking
# call into a plain KeyboardInterrupt (ray.get does), and the exit status must still say terminated.
_SIGTERMS: list[int] = []


def _terminate(signum: int, frame: object) -> None:
    _SIGTERMS.append(signum)
    raise Terminated


def _one_line(err: BaseException) -> str:
    return " ".join(str(err).split())


def _wall_time(prog: str, stage: str, seconds: float) -> None:
    """A stage that ran for more than a minute ends with its wall time and the machine, to compare with the docs'."""
    if seconds < WALL_TIME_AFTER_S:
        return
    from pipeline.execution.progress import duration
    from pipeline.records.run import Machine

    print(f"{prog} {stage}: {duration(seconds)} on {Machine.here().describe()}", file=sys.stderr, flush=True)


def main(argv: Sequence[str] | None = None, *, prog: str = "tendon-finger") -> int:
    """Runs one stage; returns the exit status (argparse's own usage errors exit 2 through SystemExit)."""
    parser = build_parser(prog)
    args = parser.parse_args(argv)
    _SIGTERMS.clear()
    previous = signal.signal(signal.SIGTERM, _terminate) if threading.current_thread() is threading.main_thread() \
        else None
    start = time.perf_counter()
    try:
        status = args.run(args)
        _wall_time(prog, args.stage, time.perf_counter() - start)
        return status
    except UsageError as err:
        print(f"{prog} {args.stage}: error: {_one_line(err)}", file=sys.stderr)
        return EXIT_USAGE
    except (ValueError, OSError, RuntimeError) as err:
        # Bad input, validation and I/O errors: one line, nothing half-written.
        print(f"error: {_one_line(err)}", file=sys.stderr)
        return EXIT_RUNTIME
    except KeyboardInterrupt as err:
        # Nothing half-written is left (atomic writes); a training run keeps its last epoch's last.pt.
        terminated = isinstance(err, Terminated) or bool(_SIGTERMS)
        resume = {"train": " (the run resumes from its last epoch with --resume)",
                  "benchmark": " (run it again: its finished runs are kept)"}.get(args.stage, "")
        print(f"error: {'terminated' if terminated else 'interrupted'}{resume}", file=sys.stderr)
        return EXIT_TERMINATED if terminated else EXIT_INTERRUPTED
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def console() -> int:
    """The ``tendon-finger`` console script."""
    return main()
