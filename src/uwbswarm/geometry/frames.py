"""Local frames: geodetic (WGS-84 latitude, longitude, height) <-> local East-North-Up.

The Zhang et al. 2025 dataset works in a local Cartesian frame whose origin is anchor A1; a deployment that
surveys anchors with GNSS needs the geodetic link. These are thin wrappers on :mod:`pymap3d` (which does the
geodesy) that fix the conventions used across uwbswarm: angles in **degrees** only at this boundary, heights
and local coordinates in metres, arrays of shape (..., 3) instead of three separate arguments.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pymap3d

from uwbswarm.arrays import FloatArray
from uwbswarm.errors import GeometryError

__all__ = ["enu2geodetic", "geodetic2enu"]


def _origin(origin: npt.ArrayLike) -> tuple[float, float, float]:
    o = np.asarray(origin, dtype=np.float64)
    if o.shape != (3,) or not np.isfinite(o).all():
        raise GeometryError(f"origin has shape {o.shape}; expected (3,) = (lat_deg, lon_deg, h_m), finite")
    if abs(o[0]) > 90.0:
        raise GeometryError(f"origin latitude {o[0]!r} deg is outside [-90, 90]")
    return float(o[0]), float(o[1]), float(o[2])


def _triples(values: npt.ArrayLike, name: str) -> FloatArray:
    v = np.asarray(values, dtype=np.float64)
    if v.ndim < 1 or v.shape[-1] != 3:
        raise GeometryError(f"{name} have shape {v.shape}; expected (..., 3)")
    return v


def geodetic2enu(geodetic: npt.ArrayLike, origin: npt.ArrayLike) -> FloatArray:
    """Geodetic points to local East-North-Up coordinates about ``origin``.

    Parameters
    ----------
    geodetic : (..., 3) float
        Latitude (deg), longitude (deg), ellipsoidal height (m), WGS-84.
    origin : (3,) float
        Latitude (deg), longitude (deg), height (m) of the local frame origin.

    Returns
    -------
    (..., 3) float64, m
        East, north, up.
    """
    g = _triples(geodetic, "geodetic points")
    lat0, lon0, h0 = _origin(origin)
    e, n, u = pymap3d.geodetic2enu(g[..., 0], g[..., 1], g[..., 2], lat0, lon0, h0)
    return np.stack([np.asarray(e), np.asarray(n), np.asarray(u)], axis=-1).astype(np.float64)


def enu2geodetic(enu: npt.ArrayLike, origin: npt.ArrayLike) -> FloatArray:
    """Local East-North-Up coordinates about ``origin`` to geodetic points.

    Parameters
    ----------
    enu : (..., 3) float, m
    origin : (3,) float
        Latitude (deg), longitude (deg), height (m) of the local frame origin.

    Returns
    -------
    (..., 3) float64
        Latitude (deg), longitude (deg), ellipsoidal height (m), WGS-84.
    """
    v = _triples(enu, "ENU points")
    lat0, lon0, h0 = _origin(origin)
    lat, lon, h = pymap3d.enu2geodetic(v[..., 0], v[..., 1], v[..., 2], lat0, lon0, h0)
    return np.stack([np.asarray(lat), np.asarray(lon), np.asarray(h)], axis=-1).astype(np.float64)
