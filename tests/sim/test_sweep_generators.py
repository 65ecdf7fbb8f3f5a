"""Parametric formation generators for any number of UAVs, by name, in sweeps and from the CLI."""

from __future__ import annotations

import numpy as np
import pytest

from uwbswarm.errors import ConfigError
from uwbswarm.sim import zhang_scene
from uwbswarm.sim.sweep import make_flight, run_sweep, sweep_tasks


@pytest.mark.parametrize(
    ("name", "k"), [("ring-12", 12), ("dispersal-10", 10), ("climb-5", 5), ("grid-9", 9)]
)
def test_generated_flights_have_k_uavs_inside_the_box(name: str, k: int) -> None:
    scene = zhang_scene("indoor")
    plan = make_flight(name, scene)
    assert plan.shape == (30, k, 3)
    lo, hi = scene.anchors.min(axis=0), scene.anchors.max(axis=0)
    pts = plan.reshape(-1, 3)
    assert np.all(pts >= lo - 1e-9) and np.all(pts <= hi + 1e-9)


def test_sweep_runs_a_generated_formation() -> None:
    tasks = sweep_tasks(["zhang-outdoor"], ["gaussian-0.1"], ["ring-6"], ["gn"], replicates=2, seed=3)
    table = run_sweep(tasks, scheduler="serial")
    assert len(table) == 2
    numeric = table.select_dtypes("number").drop(columns=["replicate"], errors="ignore")
    assert np.isfinite(numeric.to_numpy(dtype=float)).all()


@pytest.mark.parametrize("name", ["ring-x", "spiral-5", "ring"])
def test_unknown_generator_names_are_config_errors(name: str) -> None:
    with pytest.raises(ConfigError, match="generator"):
        make_flight(name, zhang_scene("outdoor"))
