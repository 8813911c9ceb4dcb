"""Command line: ``python -m pipeline <stage> [options]`` (the same as ``tendon-finger``)."""

from pipeline.cli.main import main

raise SystemExit(main(prog="python -m pipeline"))
