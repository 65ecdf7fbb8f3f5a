"""Outputs that are never half-written: checked before any work, files renamed into place, trees moved whole.

==========  ===========================================================================================
output      how it is written
==========  ===========================================================================================
a file      :func:`write_atomic`: to a temporary name beside it, then renamed; a failed or killed run
            leaves the previous file, or none (every table, estimate file and report file)
a tree      :func:`write_folder`: into a temporary folder beside it, then moved into place (a converted
            dataset, a simulated campaign, a report folder); a failure leaves the folder as it was
a stream    appended and flushed as it arrives (a capture, live NDJSON fixes), never truncated: see
            :func:`check_stream_output`
==========  ===========================================================================================

:func:`check_parent` and :func:`check_folder_output` (with :func:`uwbswarm.io.estimates.check_output` for
files of a known format) are what a command calls on its ``-o`` before any work, so that a bad path fails
at once with one line instead of a traceback after the work.
"""

from __future__ import annotations

import os
import secrets
import shutil
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path

from uwbswarm.errors import ConfigError

__all__ = ["check_folder_output", "check_parent", "check_stream_output", "write_atomic", "write_folder"]


def check_parent(path: str | Path) -> Path:
    """Check that the nearest existing ancestor of ``path`` is a writable folder (missing ones get made)."""
    p = Path(path)
    probe = p.parent if str(p.parent) else Path(".")
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        raise ConfigError(f"{p}: parent {probe} is not a folder")
    if not os.access(probe, os.W_OK):
        raise ConfigError(f"{p}: folder {probe} is not writable")
    # os.access says yes to root anywhere, and to file systems that take no files (/proc): try one.
    try:
        fd, name = tempfile.mkstemp(prefix=".uwbswarm-probe-", dir=probe)
    except OSError as err:
        raise ConfigError(f"{p}: cannot write in {probe}: {err.strerror or err}") from err
    os.close(fd)
    os.unlink(name)
    return p


def check_folder_output(path: str | Path) -> Path:
    """Check that the folder ``path`` can be written (not a file, its parent a writable folder)."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"{p}: exists and is not a folder (the output is a folder)")
    check_parent(p / "file" if p.is_dir() else p)  # an existing folder must take files itself
    return p


def check_stream_output(path: str | Path, append: bool = False, what: str = "output") -> Path:
    """Check that a stream (a capture, NDJSON fixes: appended as it arrives) may be written at ``path``.

    A stream output is never truncated: a file that already holds bytes is refused unless ``append``.
    ``what`` names the output in the messages (``capture output``, ``-o fixes file``).

    Raises
    ------
    ConfigError
        ``path`` is a folder, its parent is not a writable folder, or it holds bytes and ``append`` is off.
    """
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"{what} {p} is a directory; expected a file path")
    try:
        check_parent(p)
    except ConfigError as err:
        raise ConfigError(f"{what} {err}") from err
    if not append and p.is_file() and p.stat().st_size > 0:
        raise ConfigError(
            f"{what} {p} already holds {p.stat().st_size} bytes; it is never overwritten: append to it "
            "(--force) or give another file name"
        )
    return p


def write_atomic(path: str | Path, write: Callable[[Path], object]) -> Path:
    """Call ``write(tmp)`` on a temporary file beside ``path``, then rename it to ``path``.

    The temporary name keeps the suffix (``.name.part.csv``), which names the format for writers that go by
    it. A failure (or a kill) leaves the previous file, or none; an ``OSError`` becomes a one-line
    :class:`~uwbswarm.errors.ConfigError` naming the path.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.part{path.suffix}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write(tmp)
        os.replace(tmp, path)
    except OSError as err:
        raise ConfigError(f"{path}: cannot write: {err.strerror or err}") from err
    finally:
        tmp.unlink(missing_ok=True)
    return path


def write_folder(folder: str | Path, write: Callable[[Path], Iterable[Path]]) -> tuple[Path, ...]:
    """Write a tree with ``write(tmp)`` into a temporary folder beside ``folder``, then move it into place.

    When ``folder`` does not exist the temporary folder is renamed to it. When it does, each top-level entry
    of the new tree replaces the entry of the same name (a folder is swapped whole); the other entries stay.
    A failed ``write``, or an entry where a file should replace a folder or the other way round (checked
    before anything is moved), leaves ``folder`` as it was and no temporary folder behind.

    Returns
    -------
    tuple of Path
        The paths ``write`` returned, moved to their places under ``folder``.
    """
    target = check_folder_output(folder)
    tmp = target.with_name(f".{target.name}.part-{os.getpid()}-{secrets.token_hex(4)}")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp.mkdir()  # mkdir, not mkdtemp: the folder gets the umask's mode, as any folder the user makes
        written = tuple(write(tmp))
        _move_entries(tmp, target)
    except OSError as err:
        raise ConfigError(f"{target}: cannot write: {err.strerror or err}") from err
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return tuple(target / p.relative_to(tmp) for p in written)


def _move_entries(tmp: Path, target: Path) -> None:
    if not target.exists():
        os.replace(tmp, target)
        return
    entries = sorted(tmp.iterdir())
    for new in entries:
        old = target / new.name
        if (old.exists() or old.is_symlink()) and old.is_dir() != new.is_dir():
            have, need = ("a folder", "a file") if old.is_dir() else ("a file", "a folder")
            raise ConfigError(f"{old}: exists and is {have}; the output puts {need} there")
    for new in entries:
        old = target / new.name
        if new.is_dir() and old.is_dir():
            aside = tmp / f".previous-{new.name}"  # removed with tmp
            os.replace(old, aside)
            os.replace(new, old)
        else:
            os.replace(new, old)
