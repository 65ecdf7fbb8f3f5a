"""Entry point of the ``uwbswarm`` command.

Each subcommand lives in its own module ``uwbswarm.cli.<name>`` with a ``register(subparsers)`` function that
adds its parser and sets ``func`` (a callable taking the parsed namespace and returning an exit code). This
module only wires them together and turns a :class:`~uwbswarm.errors.UwbSwarmError` into one line on stderr
and exit code 1 (usage errors exit 2 through argparse); with ``--format json`` also into a JSON object on
stdout, ``{"command", "error", "exit_code"}``, where the summary would have been.

A single-value option given twice is a usage error (:func:`uwbswarm.cli.common.once_each`), not the last
one silently.

``-v`` / ``-q`` may come before the subcommand or after it (``uwbswarm solve ... -q``): every subcommand
takes them too, and :func:`main` adds them to the top level's (one ``-v`` each, ``-q`` and ``-v`` together
still a usage error).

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
    _add_verbosity(parser, 0)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    chosen = [a for a in (argv or ()) if a in COMMANDS][:1]
    for name in chosen or COMMANDS:
        module = importlib.import_module(f"uwbswarm.cli.{name}")
        module.register(sub)
    _verbosity_below(parser)
    once_each(parser)
    return parser


#: Destinations of ``-v`` / ``-q`` given after the subcommand at depth N (``_verbose_1`` ...): argparse
#: parses a subcommand into a namespace of its own and copies it over the top level's, so under the top
#: level's names a ``-v`` after the command would replace the count before it, and ``-q`` before it with
#: ``-v`` after it would pass the mutual exclusion. :func:`_merge_verbosity` adds them up.
_AFTER = ("_verbose_", "_quiet_")


def _add_verbosity(parser: argparse.ArgumentParser, depth: int) -> None:
    """``-v`` / ``-q`` on ``parser``: the top level's (depth 0), or a subcommand's at that depth, which set
    nothing unless given (SUPPRESS), so that the top level's value stays."""
    group = parser.add_mutually_exclusive_group()
    if depth == 0:
        group.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
        group.add_argument("-q", "--quiet", action="store_true", help="no progress bars, warnings only")
        return
    verbose, quiet = (f"{name}{depth}" for name in _AFTER)
    group.add_argument(
        "-v", "--verbose", dest=verbose, action="count", default=argparse.SUPPRESS, help="more log output"
    )
    group.add_argument(
        "-q",
        "--quiet",
        dest=quiet,
        action="store_true",
        default=argparse.SUPPRESS,
        help="no progress bars, warnings only",
    )


def _verbosity_below(parser: argparse.ArgumentParser, depth: int = 0) -> None:
    """``-v`` / ``-q`` on every subcommand under ``parser``, at any depth (``bag convert ... -q``)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in dict.fromkeys(action.choices.values()):
                _add_verbosity(sub, depth + 1)
                _verbosity_below(sub, depth + 1)


def _merge_verbosity(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Add the ``-v`` / ``-q`` given after subcommands to the top level's; both kinds at once is the usage
    error that the top level's mutual exclusion gives (exit 2)."""
    given = vars(args)
    for key in [k for k in given if k.startswith(_AFTER)]:
        value = given.pop(key)
        if key.startswith("_verbose_"):
            args.verbose += value
        else:
            args.quiet = args.quiet or value
    if args.verbose and args.quiet:
        parser.error("argument -q/--quiet: not allowed with argument -v/--verbose")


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
    _merge_verbosity(parser, args)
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
        if getattr(args, "format", None) == "json":
            # A script that reads the JSON summary gets the error there too (stdout held nothing).
            import json

            # The whole command, subcommand included (``bag convert``, ``simulate sweep``).
            words = [args.command, getattr(args, "action", None), getattr(args, "simulate_command", None)]
            command = " ".join(w for w in words if w)
            print(json.dumps({"command": command, "error": f"{err}{origin}", "exit_code": 1}))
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
