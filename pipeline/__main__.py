"""Command line: ``python -m pipeline <stage> [options]``."""

from pipeline.cli.main import main

raise SystemExit(main())
