"""Shared fixtures: where the shared Zhang 2025 copy and the NLink golden vectors are.

The shared data lives beside the repository (``../shared``) on the development machines; set
``UWBSWARM_SHARED`` to point elsewhere. Tests that need it skip with a reason when it is absent.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[1]


def shared_dir() -> Path:
    """The shared folder (env ``UWBSWARM_SHARED``, default ``<repo>/../shared``)."""
    return Path(os.environ.get("UWBSWARM_SHARED", REPO.parent / "shared"))


@pytest.fixture(scope="session")
def zhang_root() -> Path:
    """The shared copy's ``Data_set/`` folder; skips the test when it is absent."""
    root = shared_dir() / "datasets" / "zhang2025" / "Data_set"
    if not root.is_dir():
        pytest.skip(f"shared Zhang 2025 copy not found at {root} (set UWBSWARM_SHARED)")
    return root


@pytest.fixture(scope="session")
def nlink_vectors() -> list[dict[str, Any]]:
    """The golden NLink frames of ``shared/data/nlink_vectors.json``; skips when absent."""
    path = shared_dir() / "data" / "nlink_vectors.json"
    if not path.is_file():
        pytest.skip(f"NLink golden vectors not found at {path} (set UWBSWARM_SHARED)")
    vectors: list[dict[str, Any]] = json.loads(path.read_text())["vectors"]
    return vectors


@pytest.fixture(scope="session")
def tiers_root() -> Path:
    """The shared TIERS UWB recordings (``datasets/tiers-uwb-relative``); skips the test when absent."""
    root = shared_dir() / "datasets" / "tiers-uwb-relative"
    if not root.is_dir():
        pytest.skip(f"shared TIERS recordings not found at {root} (set UWBSWARM_SHARED)")
    return root
