"""Monte Carlo sweeps: a dask.distributed cluster gives the same table as a serial run with the same seeds."""

from __future__ import annotations

import pandas as pd
import pytest

from uwbswarm.errors import ConfigError
from uwbswarm.sim.sweep import run_sweep, sweep_tasks


def _tasks() -> list:  # type: ignore[type-arg]
    return sweep_tasks(
        ["zhang-outdoor", "tiers-3"],
        ["gaussian-0.1", "zhang-flight"],
        ["v", "straight"],
        ["anchor-ref", "gn"],
        2,
        7,
    )


def test_distributed_cluster_equals_serial() -> None:
    from distributed import Client, LocalCluster

    tasks = _tasks()
    serial = run_sweep(tasks, scheduler="serial")
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        distributed = run_sweep(tasks, scheduler=cluster.scheduler_address)
        with Client(cluster) as client:
            assert len(client.scheduler_info()["workers"]) == 2
    pd.testing.assert_frame_equal(serial, distributed)
    assert len(serial) == 2 * 2 * 2 * 2 * 2


def test_local_threads_equal_serial_and_tidy() -> None:
    tasks = _tasks()[:8]
    a = run_sweep(tasks, scheduler="serial")
    b = run_sweep(tasks, scheduler="local")
    pd.testing.assert_frame_equal(a, b)
    assert list(a.columns[:5]) == ["scene", "noise", "flight", "estimator", "replicate"]
    # Noise matters: 10 cm Gaussian ranges give decimetre fixes, the fitted flight model worse ones.
    g = a.groupby("noise")["median_3d_m"].mean()
    assert g["gaussian-0.1"] < 0.3


def test_seeds_do_not_depend_on_task_order() -> None:
    tasks = _tasks()[:4]
    fwd = run_sweep(tasks, scheduler="serial")
    rev = run_sweep(tasks[::-1], scheduler="serial").iloc[::-1].reset_index(drop=True)
    pd.testing.assert_frame_equal(fwd, rev)


@pytest.mark.parametrize(
    ("axes", "match"),
    [
        ((["mars"], ["gaussian-0.1"], ["v"], ["gn"]), "scene 'mars'"),
        ((["tiers-x"], ["gaussian-0.1"], ["v"], ["gn"]), "tiers-<separation"),
        ((["zhang-outdoor"], ["pink"], ["v"], ["gn"]), "noise 'pink'"),
        ((["zhang-outdoor"], ["gaussian-0.1"], ["v"], ["magic"]), "magic"),
        ((["zhang-outdoor"], ["gaussian-0.1"], [], ["gn"]), "at least one value"),
    ],
)
def test_bad_axes(axes: tuple[list[str], list[str], list[str], list[str]], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        sweep_tasks(*axes)


def test_bad_scheduler_and_flight() -> None:
    with pytest.raises(ConfigError, match="scheduler 'yarn'"):
        run_sweep(_tasks()[:1], scheduler="yarn")
    bad = sweep_tasks(["zhang-outdoor"], ["gaussian-0.1"], ["loop"], ["gn"])
    with pytest.raises(ConfigError, match="flight 'loop'"):
        run_sweep(bad, scheduler="serial")


def test_twr_noise_models_rank_as_the_physics_says() -> None:
    tasks = sweep_tasks(["zhang-outdoor"], ["twr-ss", "twr-ds"], ["v"], ["gn"], 1, 3)
    table = run_sweep(tasks, scheduler="serial").set_index("noise")
    assert table.loc["twr-ds", "median_3d_m"] < 0.15 < 1.0 < table.loc["twr-ss", "median_3d_m"]
