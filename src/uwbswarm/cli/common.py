"""Helpers shared by the subcommands: output format, progress bars, options given once, the configuration
file."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from uwbswarm.errors import ConfigError

__all__ = [
    "ConfigDefaults",
    "StoreOnce",
    "add_format_option",
    "apply_config",
    "bar_size",
    "check_positive",
    "finish_config",
    "once_each",
    "progress",
    "show_progress",
    "split_config_option",
    "two_floats",
]

T = TypeVar("T")


class StoreOnce(argparse._StoreAction):
    """An option that takes one value: given twice on the command line it is an error, where argparse would
    keep the last one and drop the first without a word (``solve --anchors a.csv --anchors b.csv``). A
    ``--config`` default is not a value given: the command line replaces it. ``hint`` ends the message."""

    hint = "give it once"

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        given: set[str] = namespace.__dict__.setdefault("_options_given", set())
        if self.dest in given:
            raise argparse.ArgumentError(
                self, f"given twice ({getattr(namespace, self.dest)!r}, then {values!r}); {self.hint}"
            )
        given.add(self.dest)
        super().__call__(parser, namespace, values, option_string)


def once_each(parser: argparse.ArgumentParser) -> None:
    """Make every single-value option of ``parser`` and its subcommands an error when repeated
    (repeatable ones, ``action="append"`` or ``"count"``, are left as they are)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in dict.fromkeys(action.choices.values()):
                once_each(sub)
        elif type(action) is argparse._StoreAction and action.option_strings:
            action.__class__ = StoreOnce


def add_format_option(parser: argparse.ArgumentParser) -> None:
    """Add ``--format text|json`` to a subcommand."""
    parser.add_argument("--format", choices=("text", "json"), default="text", help="output format")


def show_progress(args: argparse.Namespace) -> bool:
    """Progress bars go to stderr, only on a terminal and not with ``-q``."""
    return not getattr(args, "quiet", False) and sys.stderr.isatty()


def progress(
    items: Iterable[T], args: argparse.Namespace, desc: str, total: int | None = None
) -> Iterator[T]:
    """Wrap an iterable in a tqdm bar on stderr when :func:`show_progress` allows it."""
    if not show_progress(args):
        yield from items
        return
    from tqdm import tqdm

    yield from tqdm(items, desc=desc, total=total, file=sys.stderr, leave=False, **bar_size())


def bar_size() -> dict[str, int]:
    """80 x 24 for tqdm when stderr is a terminal that reports no size, else nothing (tqdm follows it).

    A pseudo-terminal that nobody sized (``script``, some IDE and CI runners, agents) reports 0 x 0, and
    tqdm then draws a bar of no width hidden below a screen of no height: the user sees no progress at all.
    """
    import os

    try:
        size = os.get_terminal_size(sys.stderr.fileno())
    except (OSError, ValueError):
        return {"ncols": 80, "nrows": 24}
    out = {}
    if size.columns <= 0:
        out["ncols"] = 80
    if size.lines <= 0:
        out["nrows"] = 24
    return out


# --- the configuration file (``--config uwbswarm.toml``) ------------------------------------------------


@dataclass(frozen=True, slots=True)
class ConfigDefaults:
    """What a configuration file set for one command, for :func:`finish_config` after parsing.

    Attributes
    ----------
    path : str
        The file.
    lists : tuple of (dest, int, tuple of str)
        Repeatable options the file gave: their destination, how many items came from the file and the
        option strings (when the command line gives the option too, the file's items are dropped).
    """

    path: str
    lists: tuple[tuple[str, int, tuple[str, ...]], ...] = ()
    texts: tuple[tuple[str, str, str, tuple[str, ...]], ...] = ()

    def origin(self, args: argparse.Namespace, argv: Sequence[str], message: str) -> str:
        """Where the value an error is about came from, when the file gave it and the command line did
        not replace it: `` (X is [section] key of FILE)`` for a message that starts with the value X (a
        missing ``anchors.csv``), `` (from [section] key of FILE)`` for one that starts with its option
        (``--sigma must be ...``). Empty otherwise."""
        for dest, where, text, options in self.texts:
            given = any(tok in options or tok.split("=", 1)[0] in options for tok in argv)
            value = getattr(args, dest, None)
            kept = str(value) == text or (isinstance(value, list) and text in map(str, value))
            if given or not kept:
                continue
            # A message names a path as Path prints it ("./a.csv" -> "a.csv").
            if text and any(message.startswith(f"{n}:") for n in {text, str(Path(text))}):
                return f" ({text} is {where})"
            if any(message.startswith(f"{o} ") or message.startswith(f"{o}:") for o in options):
                return f" (from {where})"
        return ""


def split_config_option(argv: Sequence[str]) -> tuple[list[str], str | None]:
    """Take ``--config FILE`` (or ``--config=FILE``) out of ``argv``, wherever it is; return both.

    Raises
    ------
    ConfigError
        ``--config`` without a file, or given twice.
    """
    rest: list[str] = []
    path: str | None = None
    i = 0
    args = list(argv)
    while i < len(args):
        tok = args[i]
        if tok == "--":
            rest += args[i:]
            break
        value: str | None = None
        if tok == "--config":
            if i + 1 >= len(args):
                raise ConfigError("--config needs a file (a TOML file of option defaults per command)")
            value = args[i + 1]
            i += 1
        elif tok.startswith("--config="):
            value = tok.split("=", 1)[1]
        if value is not None:
            if path is not None:
                raise ConfigError(f"--config given twice ({path}, {value}); give one file")
            path = value
        else:
            rest.append(tok)
        i += 1
    return rest, path


def _subparsers(
    parser: argparse.ArgumentParser,
) -> argparse._SubParsersAction[argparse.ArgumentParser] | None:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action
    return None


def _leaf(
    parser: argparse.ArgumentParser, argv: Sequence[str]
) -> tuple[list[str], argparse.ArgumentParser] | None:
    """The chain of subcommand names in ``argv`` and the parser of the last one (None without a command)."""
    names: list[str] = []
    current = parser
    while (sub := _subparsers(current)) is not None:
        name = next((a for a in argv if a in sub.choices), None)
        if name is None:
            break
        names.append(name)
        current = sub.choices[name]
        argv = list(argv)[list(argv).index(name) + 1 :]
    return (names, current) if names else None


def _convert(action: argparse.Action, value: object, where: str) -> object:
    """One value of the file for ``action``, through the option's own type and choices."""
    if isinstance(value, (dict, list)):
        raise ConfigError(f"{where}: expected one value, got {value!r}")
    if isinstance(value, bool):
        raise ConfigError(f"{where}: {value!r} is a true/false value; this option takes a value")
    text = str(value)
    try:
        out = action.type(text) if callable(action.type) else text  # type: ignore[misc]
    except (argparse.ArgumentTypeError, TypeError, ValueError) as err:
        raise ConfigError(f"{where}: {value!r} is not valid: {err}") from err
    if action.choices is not None and out not in action.choices:
        choices = ", ".join(map(str, action.choices))
        raise ConfigError(f"{where}: {value!r} is not one of {choices}")
    return out


def _known_keys(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    keys: dict[str, argparse.Action] = {}
    for action in parser._actions:
        if isinstance(action, (argparse._HelpAction, argparse._VersionAction, argparse._SubParsersAction)):
            continue
        # -v / -q after a subcommand (uwbswarm.cli.main keeps them under "_" names) are not set from a file.
        if action.dest == argparse.SUPPRESS or action.dest.startswith("_"):
            continue
        keys[action.dest] = action
        keys[action.dest.replace("_", "-")] = action
        for opt in action.option_strings:
            if opt.startswith("--"):
                keys[opt[2:]] = action
    return keys


def apply_config(
    parser: argparse.ArgumentParser, argv: Sequence[str], path: str, commands: Sequence[str] = ()
) -> ConfigDefaults:
    """Make the options of the command in ``argv`` default to the file's table for that command.

    The file is TOML (read with :mod:`tomllib`); one table per command, keys named as the long options
    (``inter-ranges`` or ``inter_ranges``), values as on the command line (strings, numbers, true/false for
    flags, arrays for repeatable options); a command with subcommands takes a table per subcommand
    (``[dataset.convert]``) and its own keys apply to each of them. Relative paths are taken from the
    current folder, as on the command line. The command line takes precedence over the file.

    Raises
    ------
    ConfigError
        A file that cannot be read or parsed, a table for no command, a key the command does not have, or a
        value its option refuses; the message names the file, the table, the key and the value.
    """
    import tomllib

    try:
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
    except OSError as err:
        raise ConfigError(f"--config {path}: cannot read: {err.strerror or err}") from err
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"--config {path}: not valid TOML: {err}") from err
    top = _subparsers(parser)
    known = set(commands) | (set(top.choices) if top is not None else set())
    stray = [k for k in doc if k not in known]
    if stray:
        raise ConfigError(f"{path}: table(s) {stray} name no command; expected some of {sorted(known)}")
    found = _leaf(parser, argv)
    if found is None:
        return ConfigDefaults(path)
    names, leaf = found
    table: dict[str, object] = {}
    node: object = doc
    for depth, name in enumerate(names):
        if not isinstance(node, dict) or name not in node:
            break
        node = node[name]
        if not isinstance(node, dict):
            raise ConfigError(f"{path}: [{'.'.join(names[: depth + 1])}] must be a table of options")
        # A command's own keys apply to its subcommands; a deeper table's keys override them.
        table.update({k: v for k, v in node.items() if not isinstance(v, dict)})
    section = ".".join(names)
    keys = _known_keys(leaf)
    defaults: dict[str, object] = {}
    lists: list[tuple[str, int, tuple[str, ...]]] = []
    said: dict[str, tuple[str, tuple[str, ...]]] = {}  # dest -> where in the file, its option strings
    for key, value in table.items():
        where = f"{path}: [{section}] {key}"
        action = keys.get(key)
        if action is None:
            valid = sorted(
                {a.option_strings[-1].lstrip("-") if a.option_strings else a.dest for a in keys.values()}
            )
            raise ConfigError(f"{where}: no such option; expected some of {valid}")
        said[action.dest] = (f"[{section}] {key} of {path}", tuple(action.option_strings))
        if isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction)):
            if not isinstance(value, bool):
                raise ConfigError(f"{where}: {value!r}; this flag takes true or false")
            defaults[action.dest] = value if isinstance(action, argparse._StoreTrueAction) else not value
        elif isinstance(action, (argparse._CountAction, argparse._StoreConstAction)):
            raise ConfigError(f"{where}: this option is not set from a file; give it on the command line")
        elif isinstance(action, (argparse._AppendAction, argparse._ExtendAction)) or action.nargs in (
            "+",
            "*",
        ):
            items = value if isinstance(value, list) else [value]
            converted = [_convert(action, v, where) for v in items]
            defaults[action.dest] = converted
            if isinstance(action, (argparse._AppendAction, argparse._ExtendAction)):
                lists.append((action.dest, len(converted), tuple(action.option_strings)))
        elif not action.option_strings and action.nargs not in ("?", None):
            raise ConfigError(f"{where}: a positional argument of this kind is given on the command line")
        else:
            defaults[action.dest] = _convert(action, value, where)
        # An option the file gives is no longer required on the command line.
        action.required = False
        if not action.option_strings:
            action.nargs = "?" if action.nargs is None else action.nargs
            action.default = defaults[action.dest]
    leaf.set_defaults(**defaults)
    texts = tuple(
        (dest, said[dest][0], str(v), said[dest][1])
        for dest, value in defaults.items()
        for v in (value if isinstance(value, list) else [value])
    )
    return ConfigDefaults(path, tuple(lists), texts)


def finish_config(args: argparse.Namespace, argv: Sequence[str], config: ConfigDefaults) -> None:
    """After parsing: repeatable options given on the command line replace the file's items."""
    for dest, n, options in config.lists:
        given = any(tok in options or tok.split("=", 1)[0] in options for tok in argv)
        value = getattr(args, dest, None)
        if given and isinstance(value, list):
            setattr(args, dest, value[n:])


def two_floats(text: str) -> tuple[float, float]:
    """``A`` or ``A,B`` (m) -> (A, B); one value is both."""
    parts = text.split(",")
    try:
        values = [float(v) for v in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected LINK[,COMMON] in m, e.g. 0.1,0.25") from None
    if len(values) not in (1, 2):
        raise argparse.ArgumentTypeError(f"{text!r}: expected LINK[,COMMON] in m, e.g. 0.1,0.25")
    return (values[0], values[-1])


def check_positive(option: str, value: float | None, unit: str, *, least: float | None = None) -> None:
    """A :class:`ConfigError` unless ``value`` (None: not given) is a finite number above 0, or at least
    ``least``: an option's value out of its range is a uwbswarm error (exit 1, one line naming the option,
    value and unit), one that does not parse is argparse's (exit 2)."""
    import math

    if value is None:
        return
    ok = math.isfinite(value) and (value >= least if least is not None else value > 0)
    if not ok:
        want = f"a finite number >= {least:g}" if least is not None else "a finite number > 0"
        raise ConfigError(f"{option} {value:g}{' ' + unit if unit else ''}; expected {want}")
