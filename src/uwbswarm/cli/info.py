"""``uwbswarm info``: versions of the package, Python and its dependencies."""

from __future__ import annotations

import argparse
import json
import platform
import re
from importlib import metadata
from typing import Any

from uwbswarm import __version__
from uwbswarm.cli.common import add_format_option

__all__ = ["collect_versions", "register"]

#: Runtime requirements that are not distribution names of their own (``dask[distributed]`` brings this).
_ALSO = ("distributed",)


def _dependencies() -> list[str]:
    """The distribution names of uwbswarm's runtime requirements, from its installed metadata (so the list
    cannot drift from pyproject.toml); extras for the tests are left out."""
    try:
        requires = metadata.requires("uwbswarm") or []
    except metadata.PackageNotFoundError:  # running from a source tree that is not installed
        return []
    names = [re.split(r"[\s\[<>=!~;]", r, maxsplit=1)[0] for r in requires if "extra ==" not in r]
    return [*names, *_ALSO]


def collect_versions() -> dict[str, str]:
    """Return ``{name: version}`` for uwbswarm, Python and each dependency ("not installed" if absent)."""
    versions = {"uwbswarm": __version__, "python": platform.python_version()}
    for name in _dependencies():
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def _run(args: argparse.Namespace) -> int:
    versions = collect_versions()
    if args.format == "json":
        print(json.dumps(versions, indent=2))
    else:
        width = max(map(len, versions))
        for name, version in versions.items():
            print(f"{name:<{width}}  {version}")
    return 0


def register(sub: Any) -> None:
    """Add the ``info`` subcommand."""
    parser = sub.add_parser("info", help="versions of uwbswarm and its dependencies")
    add_format_option(parser)
    parser.set_defaults(func=_run)
