"""Fixtures of the protocol tests."""

from __future__ import annotations

from typing import Any

import pytest


@pytest.fixture(scope="session")
def vectors_by_id(nlink_vectors: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """The golden vectors keyed by their id."""
    return {v["id"]: v for v in nlink_vectors}
