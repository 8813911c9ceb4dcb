"""Command line: ``python -m pipeline <stage> [options]``."""

from pipeline.cli import main

raise SystemExit(main())
