"""The compiled loops' cache folder of an install the user cannot write to."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

import uwbswarm


def _unwritable_install(monkeypatch: pytest.MonkeyPatch, also: tuple[str, ...] = ()) -> None:
    real = os.access

    def access(path: str | os.PathLike[str], mode: int) -> bool:
        text = str(path)
        if text.endswith("solvers") or any(text.startswith(a) for a in also):
            return False
        return real(path, mode)

    monkeypatch.setattr(os, "access", access)
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)


def test_a_read_only_install_caches_in_the_users_cache_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _unwritable_install(monkeypatch)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    uwbswarm._numba_cache_dir()
    assert os.environ["NUMBA_CACHE_DIR"] == str(tmp_path / "cache" / "uwbswarm")
    assert (tmp_path / "cache" / "uwbswarm").is_dir()


def test_without_a_writable_home_it_caches_in_the_temp_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _unwritable_install(monkeypatch, also=(str(tmp_path / "home"),))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "home"))
    monkeypatch.setattr("tempfile.gettempdir", lambda: str(tmp_path / "tmp"))
    uwbswarm._numba_cache_dir()
    assert os.environ["NUMBA_CACHE_DIR"].startswith(str(tmp_path / "tmp" / "uwbswarm-numba-"))


def test_a_cache_folder_the_user_set_is_kept(monkeypatch: pytest.MonkeyPatch) -> None:
    _unwritable_install(monkeypatch)
    monkeypatch.setenv("NUMBA_CACHE_DIR", "/somewhere/mine")
    uwbswarm._numba_cache_dir()
    assert os.environ["NUMBA_CACHE_DIR"] == "/somewhere/mine"
