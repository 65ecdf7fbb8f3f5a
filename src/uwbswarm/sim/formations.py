"""Parametric formation flights for any number of UAVs.

Every generator returns planned positions ``(P, K, 3)`` in metres (P trajectory points, K UAVs), the same
layout as the Zhang ``Flying_path`` arrays, so they plug into the same simulation and solvers:

- :func:`formation_offsets`: the slots of a ``line``, ``v``, ``grid`` or ``circle`` formation around its
  centre, with +x the direction of travel;
- :func:`straight_flight`: a rigid formation translated along a segment (Zhang "straight");
- :func:`climb_flight`: the same, climbing to a height and coming back down (Zhang "climb");
- :func:`circle_flight`: UAVs spaced on a ring that rotates while climbing (Zhang "circle" patrol);
- :func:`disperse_flight`: a tight cluster spreading to slots that cover an area while climbing
  (Zhang "disperse").
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray
from uwbswarm.choice import Choice
from uwbswarm.errors import ConfigError

__all__ = [
    "FormationShape",
    "circle_flight",
    "climb_flight",
    "disperse_flight",
    "formation_offsets",
    "straight_flight",
]


class FormationShape(Choice):
    """Slot patterns of :func:`formation_offsets`."""

    __label__ = "formation"

    LINE = "line"
    V = "v"
    GRID = "grid"
    CIRCLE = "circle"


def _check(k: int, points: int) -> None:
    if k < 1:
        raise ConfigError(f"formation: need at least 1 UAV; got {k}")
    if points < 2:
        raise ConfigError(f"formation: need at least 2 trajectory points; got {points}")


def formation_offsets(shape: str | FormationShape, k: int, spacing_m: float = 1.5) -> FloatArray:
    """Slot offsets of ``k`` UAVs around the formation centre (centroid at the origin).

    Parameters
    ----------
    shape : "line", "v", "grid" or "circle"
        ``line`` is abreast (along y); ``v`` has its apex leading in +x; ``grid`` is the smallest near-square
        grid; ``circle`` spaces the UAVs ``spacing_m`` apart along a ring.
    k : int
    spacing_m : float, m
        Distance between neighbouring slots.

    Returns
    -------
    (K, 3) float64, m (z = 0)
    """
    shape = FormationShape.parse(shape)
    if k < 1:
        raise ConfigError(f"formation: need at least 1 UAV; got {k}")
    if not spacing_m > 0:
        raise ConfigError(f"formation: spacing must be positive; got {spacing_m} m")
    i = np.arange(k, dtype=np.float64)
    if shape is FormationShape.LINE:
        xy = np.column_stack([np.zeros(k), i * spacing_m])
    elif shape is FormationShape.V:
        # Slot 0 is the apex; the others alternate left/right, each rank one spacing further back.
        rank = np.ceil(i / 2.0)
        side = np.where(i % 2 == 1, 1.0, -1.0) * (i > 0)
        step = spacing_m / np.sqrt(2.0)
        xy = np.column_stack([-rank * step, side * rank * step])
    elif shape is FormationShape.GRID:
        cols = int(np.ceil(np.sqrt(k)))
        xy = np.column_stack([-(i // cols) * spacing_m, (i % cols) * spacing_m])
    else:
        radius = spacing_m / (2.0 * np.sin(np.pi / k)) if k > 1 else 0.0
        ang = 2.0 * np.pi * i / k
        xy = np.column_stack([radius * np.cos(ang), radius * np.sin(ang)])
    xy = xy - xy.mean(axis=0)
    return np.column_stack([xy, np.zeros(k)])


def _along(start: npt.ArrayLike, end: npt.ArrayLike, points: int) -> FloatArray:
    s = np.asarray(start, dtype=np.float64)
    e = np.asarray(end, dtype=np.float64)
    if s.shape != (3,) or e.shape != (3,):
        raise ConfigError(f"formation: start and end must be (3,) points; got {s.shape} and {e.shape}")
    u = np.linspace(0.0, 1.0, points)[:, None]
    return np.asarray(s + u * (e - s), dtype=np.float64)


def straight_flight(
    k: int,
    start: npt.ArrayLike = (3.0, 5.0, 4.8),
    end: npt.ArrayLike = (15.0, 5.0, 4.8),
    shape: str | FormationShape = "v",
    points: int = 30,
    spacing_m: float = 1.5,
) -> FloatArray:
    """A rigid formation whose centre moves straight from ``start`` to ``end`` (m): ``(P, K, 3)``."""
    _check(k, points)
    centre = _along(start, end, points)
    return np.asarray(centre[:, None, :] + formation_offsets(shape, k, spacing_m)[None], dtype=np.float64)


def climb_flight(
    k: int,
    start: npt.ArrayLike = (3.0, 5.0, 2.4),
    end: npt.ArrayLike = (14.0, 5.0, 2.4),
    peak_altitude_m: float = 7.5,
    shape: str | FormationShape = "v",
    points: int = 30,
    spacing_m: float = 1.5,
) -> FloatArray:
    """A formation moving from ``start`` to ``end`` that climbs to ``peak_altitude_m`` and returns.

    The altitude follows a trapezoid: climb over the first third, level in the middle third, descend back to
    the end altitude over the last third. Returns ``(P, K, 3)`` (m).
    """
    _check(k, points)
    centre = _along(start, end, points)
    u = np.linspace(0.0, 1.0, points)
    lift = np.clip(np.minimum(3.0 * u, 3.0 * (1.0 - u)), 0.0, 1.0)
    base = centre[:, 2].copy()
    centre[:, 2] = base + lift * (peak_altitude_m - base)
    return np.asarray(centre[:, None, :] + formation_offsets(shape, k, spacing_m)[None], dtype=np.float64)


def circle_flight(
    k: int,
    centre: npt.ArrayLike = (7.0, 5.3),
    radius_m: float = 3.5,
    start_altitude_m: float = 0.55,
    altitude_m: float = 4.5,
    turns: float = 0.5,
    points: int = 30,
) -> FloatArray:
    """UAVs evenly spaced on a ring that rotates by ``turns`` revolutions while climbing: ``(P, K, 3)`` (m).

    The climb takes the first half of the flight; the ring then patrols at ``altitude_m``.
    """
    _check(k, points)
    c = np.asarray(centre, dtype=np.float64)
    if c.shape != (2,) or not radius_m > 0:
        raise ConfigError(f"circle_flight: centre must be (x, y) and radius positive; got {c}, {radius_m}")
    u = np.linspace(0.0, 1.0, points)[:, None]
    ang = 2.0 * np.pi * (np.arange(k)[None, :] / k + turns * u)
    z = start_altitude_m + np.clip(2.0 * u, 0.0, 1.0) * (altitude_m - start_altitude_m)
    out = np.empty((points, k, 3))
    out[..., 0] = c[0] + radius_m * np.cos(ang)
    out[..., 1] = c[1] + radius_m * np.sin(ang)
    out[..., 2] = np.broadcast_to(z, (points, k))
    return out


def disperse_flight(
    k: int,
    centre: npt.ArrayLike = (4.5, 3.6),
    area: tuple[float, float, float, float] = (0.5, 13.5, 0.5, 10.5),
    start_altitude_m: float = 0.55,
    altitude_m: float = 4.6,
    cluster_spacing_m: float = 0.8,
    points: int = 30,
) -> FloatArray:
    """A tight grid cluster at ``centre`` spreading to a grid covering ``area`` while climbing: ``(P, K, 3)``.

    Parameters
    ----------
    area : (x_min, x_max, y_min, y_max), m
        The final slots form the smallest near-square grid over this rectangle (corners included).
    """
    _check(k, points)
    x0, x1, y0, y1 = area
    if not (x1 > x0 and y1 > y0):
        raise ConfigError(f"disperse_flight: area {area} is empty; expected x_min < x_max, y_min < y_max")
    c = np.asarray(centre, dtype=np.float64)
    start_xy = formation_offsets("grid", k, cluster_spacing_m)[:, :2] + c
    cols = int(np.ceil(np.sqrt(k)))
    rows = int(np.ceil(k / cols))
    gx = np.linspace(x0, x1, cols) if cols > 1 else np.array([(x0 + x1) / 2])
    gy = np.linspace(y0, y1, rows) if rows > 1 else np.array([(y0 + y1) / 2])
    slots = np.array([(gx[j % cols], gy[j // cols]) for j in range(k)])
    u = np.linspace(0.0, 1.0, points)[:, None, None]
    xy = start_xy[None] + u * (slots - start_xy)[None]
    z = start_altitude_m + u[..., 0] * (altitude_m - start_altitude_m)
    return np.concatenate([xy, np.broadcast_to(z[..., None], (points, k, 1))], axis=2)
