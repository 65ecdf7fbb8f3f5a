"""The ``uwbswarm`` command line: argparse glue over library functions."""

from __future__ import annotations

from uwbswarm.cli.main import main

__all__ = ["main"]
