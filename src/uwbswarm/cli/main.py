"""Entry point of the ``uwbswarm`` command.

Each subcommand lives in its own module ``uwbswarm.cli.<name>`` with a ``register(subparsers)`` function that
adds its parser and sets ``func`` (a callable taking the parsed namespace and returning an exit code). This
module only wires them together and turns a :class:`~uwbswarm.errors.UwbSwarmError` into one line on stderr
and exit code 1 (usage errors exit 2 through argparse).

A single-value option given twice is a usage error (:func:`uwbswarm.cli.common.once_each`), not the last
one silently.

``--config FILE`` (anywhere on the line) reads option defaults from a TOML file, one table per command
(``[solve]``, ``[live]``, ``[dataset.convert]`` ...): a lab keeps its anchors, scene, mapping and estimator
settings in one file, and the command line takes precedence (:func:`uwbswarm.cli.common.apply_config`).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Sequence

from uwbswarm import __version__
from uwbswarm.cli.common import apply_config, finish_config, once_each, split_config_option
from uwbswarm.errors import UwbSwarmError

__all__ = ["build_parser", "main"]

#: Subcommand modules, in the order they appear in ``uwbswarm --help``.
COMMANDS: tuple[str, ...] = (
    "info",
    "decode",
    "evaluate",
    "record",
    "emulate",
    "demo",
    "live",
    "dataset",
    "bag",
    "validate",
    "solve",
    "calibrate",
    "crlb",
    "simulate",
)


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """Build the top-level parser.

    When ``argv`` names a subcommand only that module is imported, so a command does not pay for the
    imports of all the others (matplotlib, scipy.stats, dask...); otherwise (``--help``, no command) every
    subcommand is registered.
    """
    parser = argparse.ArgumentParser(
        prog="uwbswarm",
        description="UWB cooperative navigation and positioning of UAV clusters.",
    )
    parser.add_argument("--version", action="version", version=f"uwbswarm {__version__}")
    parser.add_argument(
        "--config",
        metavar="FILE",
        help="TOML file of option defaults, one table per command ([solve], [live] ...); the command line "
        "takes precedence",
    )
    verbosity = parser.add_mutually_exclusive_group()
    verbosity.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    verbosity.add_argument("-q", "--quiet", action="store_true", help="no progress bars, warnings only")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    chosen = [a for a in (argv or ()) if a in COMMANDS][:1]
    for name in chosen or COMMANDS:
        module = importlib.import_module(f"uwbswarm.cli.{name}")
        module.register(sub)
    once_each(parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the process exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        argv, config_path = split_config_option(argv)
        parser = build_parser(argv)
        config = apply_config(parser, argv, config_path, COMMANDS) if config_path is not None else None
    except UwbSwarmError as err:
        print(f"uwbswarm: error: {err}", file=sys.stderr)
        return 1
    args = parser.parse_args(argv)
    vars(args).pop("_options_given", None)  # once_each's record, not an option
    if config is not None:
        finish_config(args, argv, config)
    level = {0: logging.WARNING, 1: logging.INFO}.get(args.verbose, logging.DEBUG)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    if args.command is None:
        parser.print_help()
        return 2
    try:
        code: int = args.func(args)
    except UwbSwarmError as err:
        origin = config.origin(args, argv, str(err)) if config is not None else ""
        print(f"uwbswarm {args.command}: error: {err}{origin}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"uwbswarm {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader went away (``uwbswarm ... | head``): stop quietly, as Unix tools do on SIGPIPE. Point
        # stdout at /dev/null so that the interpreter's final flush does not raise again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
