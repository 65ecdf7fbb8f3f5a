"""Fixtures of the io tests: the synthetic dataset, written once per session, and private copies of it."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from zhang_synthetic import make_dataset

from uwbswarm.io import ZhangDataset, write_dataset


@pytest.fixture(scope="session")
def synthetic() -> ZhangDataset:
    """The synthetic dataset object."""
    return make_dataset()


@pytest.fixture(scope="session")
def synthetic_root(tmp_path_factory: pytest.TempPathFactory, synthetic: ZhangDataset) -> Path:
    """The synthetic dataset written in the Zhang layout (read-only: copy it before corrupting)."""
    root = tmp_path_factory.mktemp("synthetic") / "Data_set"
    write_dataset(root, synthetic)
    return root


@pytest.fixture
def synthetic_copy(tmp_path: Path, synthetic_root: Path) -> Path:
    """A private copy of the synthetic dataset, free to corrupt."""
    return Path(shutil.copytree(synthetic_root, tmp_path / "Data_set"))
