"""Monte Carlo sweeps over scene x noise model x flight x estimator, run as Dask tasks.

A sweep is the Cartesian product of its axes times ``replicates``. Each cell is one task: simulate the
flight's ranges in the scene with the noise model, fix every epoch with the estimator
(:func:`uwbswarm.solvers.solve`), and score the fixes against the truth. Every task draws from its own
generator, seeded by ``numpy.random.SeedSequence(seed).spawn`` in the fixed order of the task list, so the
numbers do not depend on where or in which order the tasks run: a local run, a cluster run and
:func:`run_sweep` with ``scheduler="serial"`` give identical tables.

Axes (names accepted by :func:`sweep_tasks`):

- scene: ``zhang-outdoor``, ``zhang-indoor``, ``tiers-<separation>`` (e.g. ``tiers-1.2``);
- noise: ``gaussian-<sigma m>`` (e.g. ``gaussian-0.1``), ``zhang-los`` (fitted LOS model, channel 2),
  ``zhang-flight`` (fitted model with the flight NLOS and stale shares), ``twr-ss`` / ``twr-ds`` (the clock
  error of single-sided / asymmetric double-sided TWR, +-20 ppm, 1 ms replies, plus 5 cm noise);
- flight: the Zhang plans ``straight``, ``climb``, ``circle``, ``disperse`` (planned 30-point formations,
  shifted into the scene if needed), parametric ``line``/``v``/``grid`` (straight flights of 7 UAVs), the
  parametric generators for any number K of UAVs as ``<generator>-<K>`` with generator ``line``, ``v``,
  ``grid`` (straight flights in that shape), ``climb`` (V climbing and descending), ``ring`` (a ring that
  climbs and patrols) or ``dispersal`` (a cluster spreading over the area), e.g. ``ring-12``, all fitted
  into the scene, and ``hover`` (one UAV hovering at 5 m over the scene centre for 100 epochs);
- estimator: any :class:`uwbswarm.solvers.Method` value (``anchor-ref``, ``lls``, ``wls``, ``gn``, ...).

Schedulers: ``"serial"`` (no Dask), ``"local"`` (default: Dask's threaded scheduler, no setup),
``"processes"``, or the address of a running ``dask.distributed`` scheduler (``tcp://HOST:PORT``).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

from uwbswarm.arrays import FloatArray
from uwbswarm.errors import ConfigError
from uwbswarm.ranging.models import Chain, GaussianNoise, RangeErrorModel, TwrClockError
from uwbswarm.ranging.zhang import zhang_error_model
from uwbswarm.sim.formations import circle_flight, climb_flight, disperse_flight, straight_flight
from uwbswarm.sim.scenes import Scene, ZhangFlight, planned_flight, zhang_scene
from uwbswarm.sim.tiers import tiers_scene
from uwbswarm.solvers import Method, solve

__all__ = [
    "SweepTask",
    "make_error_model",
    "make_flight",
    "make_scene",
    "run_sweep",
    "run_task",
    "sweep_tasks",
]

_RESULT_COLUMNS = (
    "epochs",
    "fixes",
    "mean_3d_m",
    "median_3d_m",
    "p95_3d_m",
    "rms_axis_m",
    "median_xy_m",
    "median_z_m",
)


@dataclass(frozen=True, slots=True)
class SweepTask:
    """One cell of a sweep; ``seed`` is this task's own SeedSequence entropy (see the module docstring)."""

    scene: str
    noise: str
    flight: str
    estimator: str
    replicate: int
    seed: tuple[int, ...]


def make_scene(name: str) -> Scene:
    """A scene by sweep name (module docstring)."""
    key = name.strip().lower()
    if key.startswith("zhang-"):
        return zhang_scene(key.removeprefix("zhang-"))
    if key.startswith("tiers-"):
        try:
            return tiers_scene(float(key.removeprefix("tiers-")))
        except ValueError as err:
            raise ConfigError(f"sweep scene {name!r}: expected tiers-<separation m>, e.g. tiers-1.2") from err
    raise ConfigError(f"sweep scene {name!r} unknown; expected zhang-outdoor, zhang-indoor or tiers-<m>")


def make_error_model(name: str) -> RangeErrorModel:
    """A noise model by sweep name (module docstring)."""
    key = name.strip().lower()
    if key.startswith("gaussian-"):
        try:
            return GaussianNoise(float(key.removeprefix("gaussian-")))
        except ValueError as err:
            raise ConfigError(
                f"sweep noise {name!r}: expected gaussian-<sigma m>, e.g. gaussian-0.1"
            ) from err
    if key in ("twr-ss", "twr-ds"):
        # Clock physics of the scheme plus 5 cm of leading-edge noise.
        scheme = "ss" if key == "twr-ss" else "ds-asymmetric"
        return Chain((TwrClockError(scheme), GaussianNoise(0.05)))
    if key == "zhang-los":
        return zhang_error_model("outdoor", 2, nlos_probability=0.0, stale_probability=0.0)
    if key == "zhang-flight":
        return zhang_error_model("outdoor", 2)
    raise ConfigError(
        f"sweep noise {name!r} unknown; expected gaussian-<sigma>, twr-ss, twr-ds, zhang-los or zhang-flight"
    )


def make_flight(name: str, scene: Scene) -> FloatArray:
    """Planned positions ``(P, K, 3)`` (m) of a flight by sweep name, placed inside ``scene``."""
    key = name.strip().lower()
    lo, hi = scene.anchors.min(axis=0), scene.anchors.max(axis=0)
    centre = (lo + hi) / 2
    if key in {f.value for f in ZhangFlight}:
        plan = planned_flight(key)
        if scene.name.startswith("zhang-"):
            return plan
        # Centre the formation over the scene (the TIERS scenes are centred on the origin).
        shift = centre - plan.reshape(-1, 3).mean(axis=0)
        shift[2] = 0.0
        return np.asarray(plan + shift, dtype=np.float64)
    if key in ("line", "v", "grid"):
        z = max(float(hi[2]) - 1.0, 3.0)
        span = max(float(hi[0] - lo[0]) * 0.35, 3.0)
        start = (centre[0] - span, centre[1], z)
        end = (centre[0] + span, centre[1], z)
        return straight_flight(7, start=start, end=end, shape=key)
    generated = _generated_flight(key, lo, hi)
    if generated is not None:
        return generated
    if key == "hover":
        hover = np.array([centre[0], centre[1], max(float(hi[2]), 0.0) + 5.0], dtype=np.float64)
        return np.asarray(np.tile(hover, (100, 1, 1)), dtype=np.float64)
    raise ConfigError(
        f"sweep flight {name!r} unknown; expected straight, climb, circle, disperse, line, v, grid, hover or "
        "<generator>-<K> with generator line, v, grid, climb, ring or dispersal (e.g. ring-12)"
    )


def _generated_flight(key: str, lo: FloatArray, hi: FloatArray) -> FloatArray | None:
    """``<generator>-<K>``: a parametric formation of K UAVs fitted into the anchors' box; None otherwise."""
    gen, _, count = key.rpartition("-")
    if gen not in _GENERATORS or not count.isdigit():
        return None
    k = int(count)
    size = hi - lo
    centre = (lo + hi) / 2
    z = max(float(hi[2]) - 1.0, 3.0)  # a metre under the top anchors, at least 3 m
    if gen in ("line", "v", "grid"):
        span = max(float(size[0]) * 0.35, 3.0)
        start, end = (centre[0] - span, centre[1], z), (centre[0] + span, centre[1], z)
        return straight_flight(k, start=start, end=end, shape=gen)
    if gen == "climb":
        span = max(float(size[0]) * 0.3, 3.0)
        low = float(lo[2]) + 0.3 * max(float(size[2]), 1.0)
        return climb_flight(
            k,
            start=(centre[0] - span, centre[1], low),
            end=(centre[0] + span, centre[1], low),
            peak_altitude_m=z,
        )
    if gen == "ring":
        radius = max(0.3 * float(min(size[0], size[1])), 1.0)
        return circle_flight(k, centre=(centre[0], centre[1]), radius_m=radius, altitude_m=z)
    margin = 0.05 * size
    area = (
        float(lo[0] + margin[0]),
        float(hi[0] - margin[0]),
        float(lo[1] + margin[1]),
        float(hi[1] - margin[1]),
    )
    return disperse_flight(k, centre=(centre[0], centre[1]), area=area, altitude_m=z)


#: Parametric generators accepted as ``<generator>-<K>`` flight names.
_GENERATORS = ("line", "v", "grid", "climb", "ring", "dispersal")


def sweep_tasks(
    scenes: Sequence[str],
    noises: Sequence[str],
    flights: Sequence[str],
    estimators: Sequence[str],
    replicates: int = 1,
    seed: int = 0,
) -> list[SweepTask]:
    """The task list of a sweep, in a fixed order, each with its own seed; names are validated here."""
    if replicates < 1:
        raise ConfigError(f"sweep: replicates must be >= 1; got {replicates}")
    for s in scenes:
        make_scene(s)
    for n in noises:
        make_error_model(n)
    for e in estimators:
        Method.parse(e)
    cells = list(itertools.product(scenes, noises, flights, estimators, range(replicates)))
    if not cells:
        raise ConfigError("sweep: every axis needs at least one value")
    children = np.random.SeedSequence(seed).spawn(len(cells))
    return [
        SweepTask(sc, no, fl, es, rep, tuple(int(v) for v in child.generate_state(4)))
        for (sc, no, fl, es, rep), child in zip(cells, children, strict=True)
    ]


def run_task(task: SweepTask) -> dict[str, object]:
    """Simulate and score one task; returns one tidy row (the task's axes and the error figures, m)."""
    rng = np.random.default_rng(np.random.SeedSequence(list(task.seed)))
    scene = make_scene(task.scene)
    plan = make_flight(task.flight, scene)
    model = make_error_model(task.noise)
    truth = plan  # the sweep scores the estimator on the ranges of the planned points themselves
    ranges = model.apply(scene.true_ranges(truth), rng)
    fixes = solve(scene.anchors, ranges, method=task.estimator).positions
    err = fixes - truth
    e3 = np.linalg.norm(err, axis=-1)
    ok = np.isfinite(e3)
    row: dict[str, object] = {k: v for k, v in asdict(task).items() if k != "seed"}
    sq = err[ok] ** 2
    row.update(
        epochs=int(e3.size),
        fixes=int(ok.sum()),
        mean_3d_m=float(e3[ok].mean()) if ok.any() else float("nan"),
        median_3d_m=float(np.median(e3[ok])) if ok.any() else float("nan"),
        p95_3d_m=float(np.percentile(e3[ok], 95)) if ok.any() else float("nan"),
        rms_axis_m=float(np.sqrt(sq.sum(axis=1) / 3).mean()) if ok.any() else float("nan"),
        median_xy_m=float(np.median(np.linalg.norm(err[ok][:, :2], axis=1))) if ok.any() else float("nan"),
        median_z_m=float(np.median(np.abs(err[ok][:, 2]))) if ok.any() else float("nan"),
    )
    return row


def run_sweep(tasks: Sequence[SweepTask], scheduler: str = "local") -> pd.DataFrame:
    """Run tasks and return one tidy row per task (columns: the axes, ``replicate``, then the figures).

    Parameters
    ----------
    tasks : sequence of SweepTask
        From :func:`sweep_tasks`.
    scheduler : str
        ``"serial"``, ``"local"`` (Dask threads), ``"processes"`` or ``"tcp://HOST:PORT"`` of a running
        dask.distributed scheduler (the workers need uwbswarm installed).
    """
    if scheduler == "serial":
        rows = [run_task(t) for t in tasks]
    else:
        from dask.base import compute
        from dask.delayed import delayed as make_delayed

        delayed = [make_delayed(run_task, pure=True)(t) for t in tasks]
        if scheduler in ("local", "threads", "processes"):
            mode = "processes" if scheduler == "processes" else "threads"
            rows = list(compute(*delayed, scheduler=mode))  # type: ignore[no-untyped-call]
        elif scheduler.startswith(("tcp://", "tls://", "inproc://")):
            from distributed import Client

            with Client(scheduler) as client:  # type: ignore[no-untyped-call]
                rows = list(client.gather(client.compute(delayed)))
        else:
            raise ConfigError(
                f"sweep scheduler {scheduler!r} unknown; expected serial, local, processes or tcp://HOST:PORT"
            )
    columns = ["scene", "noise", "flight", "estimator", "replicate", *_RESULT_COLUMNS]
    return pd.DataFrame(rows, columns=columns)
