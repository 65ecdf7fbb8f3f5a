"""Lidar ground truth (Xianjia et al. 2021, Algorithm 1): simulated point clouds and the KD-tree UAV tracker.

Point clouds (:func:`simulate_point_clouds`): a lidar at ``sensor`` sees the ground (a plane of random
returns), static clutter (tree-like vertical clusters) and the UAV, modelled as returns on the half of a small
sphere facing the sensor, their number falling with the square of the distance (at least ``min_uav_points``),
each return perturbed by Gaussian range noise.

Tracker (:func:`track_uav`): per cloud, build a :class:`scipy.spatial.cKDTree`, predict the UAV from the last
state (``p + v dt``; the paper's ``p + p_dot / T`` with T the scan period written as a rate), take the ``k``
nearest returns within ``gate_m`` of the prediction, and the new position is their centroid; the velocity is
the finite difference. The centroid of the visible surface sits nearer the sensor than the UAV centre, which
is the main bias of this ground truth (the paper quotes about 10 cm).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from uwbswarm.arrays import FloatArray
from uwbswarm.errors import ConfigError

__all__ = ["LidarScene", "LidarTrack", "simulate_point_clouds", "track_uav"]


@dataclass(frozen=True, slots=True)
class LidarScene:
    """What the simulated lidar sees besides the UAV.

    Attributes
    ----------
    sensor : (3,) tuple, m
    ground_points : int
        Ground returns per scan, uniform over ``extent_m`` x ``extent_m`` around the sensor.
    extent_m : float, m
    trees : int
        Static clutter columns (fixed for the whole sequence).
    points_per_tree : int
    uav_radius_m : float, m
    uav_points_at_1m : float
        UAV returns at 1 m; ``uav_points_at_1m / d^2`` at distance d.
    min_uav_points : int
    noise_m : float, m
        Range noise of every return.
    """

    sensor: tuple[float, float, float] = (0.0, 0.0, 0.5)
    ground_points: int = 1500
    extent_m: float = 60.0
    trees: int = 12
    points_per_tree: int = 80
    uav_radius_m: float = 0.2
    uav_points_at_1m: float = 4000.0
    min_uav_points: int = 4
    noise_m: float = 0.02


@dataclass(frozen=True, slots=True)
class LidarTrack:
    """Positions extracted by the tracker.

    Attributes
    ----------
    positions : (N, 3) float64, m
    velocities : (N, 3) float64, m/s
    n_points : (N,) int64
        UAV returns used per scan (0 when the gate was empty and the prediction was kept).
    """

    positions: FloatArray
    velocities: FloatArray
    n_points: npt.NDArray[np.int64]


def simulate_point_clouds(
    uav_positions: npt.ArrayLike, rng: np.random.Generator, scene: LidarScene | None = None
) -> list[FloatArray]:
    """One point cloud per UAV position.

    Parameters
    ----------
    uav_positions : (N, 3) float, m
    rng : numpy.random.Generator
    scene : LidarScene, optional

    Returns
    -------
    list of (P_i, 3) float64 arrays, m
    """
    sc = scene if scene is not None else LidarScene()
    uav = np.asarray(uav_positions, dtype=np.float64)
    if uav.ndim != 2 or uav.shape[1] != 3:
        raise ConfigError(f"lidar: UAV positions have shape {uav.shape}; expected (N, 3)")
    sensor = np.asarray(sc.sensor, dtype=np.float64)
    half = sc.extent_m / 2
    trunks = np.column_stack([rng.uniform(-half, half, (sc.trees, 2)), np.zeros(sc.trees)])
    clouds = []
    for p in uav:
        ground = np.column_stack(
            [rng.uniform(-half, half, (sc.ground_points, 2)), np.zeros(sc.ground_points)]
        )
        tree_pts = np.repeat(trunks, sc.points_per_tree, axis=0) + rng.normal(
            0, 0.3, (sc.trees * sc.points_per_tree, 3)
        ) * [1, 1, 0]
        tree_pts[:, 2] = rng.uniform(0.0, 6.0, len(tree_pts))
        d = float(np.linalg.norm(p - sensor))
        n_uav = max(sc.min_uav_points, int(sc.uav_points_at_1m / max(d, 1.0) ** 2))
        # Directions on the hemisphere facing the sensor.
        u = rng.standard_normal((n_uav, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        toward = (sensor - p) / max(d, 1e-9)
        u = np.where((u @ toward)[:, None] < 0, -u, u)
        uav_pts = p + sc.uav_radius_m * u
        pts = np.vstack([ground, tree_pts, uav_pts])
        # Range noise along each ray from the sensor.
        ray = pts - sensor
        ray /= np.maximum(np.linalg.norm(ray, axis=1, keepdims=True), 1e-9)
        clouds.append(pts + ray * rng.normal(0.0, sc.noise_m, (len(pts), 1)))
    return clouds


def track_uav(
    clouds: list[FloatArray],
    initial_position: npt.ArrayLike,
    dt_s: float,
    k: int = 30,
    gate_m: float = 0.8,
) -> LidarTrack:
    """Algorithm 1: KD-tree nearest-neighbour tracking of the UAV through a sequence of clouds.

    Parameters
    ----------
    clouds : list of (P_i, 3) float arrays, m
    initial_position : (3,) float, m
        Last known UAV position before the first cloud (velocity starts at 0).
    dt_s : float, s
        Scan period.
    k : int
        Neighbours queried around the prediction.
    gate_m : float, m
        Only neighbours closer than this to the prediction count as UAV returns.
    """
    if not dt_s > 0 or k < 1 or not gate_m > 0:
        raise ConfigError(f"lidar tracker: dt, k and gate must be positive; got {dt_s}, {k}, {gate_m}")
    p = np.asarray(initial_position, dtype=np.float64).copy()
    v = np.zeros(3)
    n = len(clouds)
    pos = np.empty((n, 3))
    vel = np.empty((n, 3))
    used = np.zeros(n, dtype=np.int64)
    for i, cloud in enumerate(clouds):
        tree = cKDTree(cloud)  # Generate KD tree <- P
        guess = p + v * dt_s  # MAV position prediction from the last state
        dist, idx = tree.query(guess, k=min(k, len(cloud)), distance_upper_bound=gate_m)  # KNN(kdtree, p_hat)
        idx = np.atleast_1d(idx)[np.isfinite(np.atleast_1d(dist))]
        new = cloud[idx].mean(axis=0) if len(idx) else guess  # centroid of the MAV points
        v = (new - p) / dt_s
        p = new
        pos[i], vel[i], used[i] = p, v, len(idx)
    return LidarTrack(positions=pos, velocities=vel, n_points=used)
