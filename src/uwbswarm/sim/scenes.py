"""Scenes of the Zhang et al. 2025 dataset: the two anchor boxes and the four planned formation flights.

Environment0 (outdoor) has eight anchors on the corners of an 18 x 12 x 7.9 m box, Environment1 (indoor) on an
18.8 x 15 x 6.6 m box, both with anchor A1 at the origin (values from the dataset's ``Anchors.mat``, which
stores centimetres). The planned trajectories (``Flying_path``: 7 UAVs x 30 points per flight) ship with the
package as ``sim/data/zhang_planned.npz`` (20 kB, copied once from the shared ``Flying_path`` files and
checked against them by ``tests/sim``), so simulation needs no dataset; :func:`planned_flight` can also read
them from a ``Data_set/`` folder through :mod:`uwbswarm.io`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from importlib import resources
from pathlib import Path

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray, IntArray
from uwbswarm.choice import Choice
from uwbswarm.errors import ConfigError, DatasetError
from uwbswarm.ranging.zhang import ZhangEnvironment

__all__ = [
    "ZHANG_ANCHORS_CM",
    "Scene",
    "ZhangFlight",
    "planned_flight",
    "zhang_scene",
]

#: Anchors.mat of each environment, (3, 8) centimetres as stored (rows x, y, z; column k = A(k+1)).
ZHANG_ANCHORS_CM: dict[ZhangEnvironment, tuple[tuple[int, ...], tuple[int, ...], tuple[int, ...]]] = {
    ZhangEnvironment.OUTDOOR: (
        (0, 1800, 1800, 0, 0, 1800, 1800, 0),
        (0, 0, 1200, 1200, 0, 0, 1200, 1200),
        (0, 0, 0, 0, 790, 790, 790, 790),
    ),
    ZhangEnvironment.INDOOR: (
        (0, 1880, 1880, 0, 0, 1880, 1880, 0),
        (0, 0, 1500, 1500, 0, 0, 1500, 1500),
        (0, 0, 0, 0, 660, 660, 660, 660),
    ),
}


@dataclass(frozen=True, slots=True)
class Scene:
    """Fixed anchors of a flight area.

    Attributes
    ----------
    name : str
    anchors : (M, 3) float64, m
    anchor_ids : (M,) int64
        Identifiers as the data names them (1..8 for A1..A8 in the Zhang dataset).
    """

    name: str
    anchors: FloatArray
    anchor_ids: IntArray

    def __post_init__(self) -> None:
        if self.anchors.ndim != 2 or self.anchors.shape[1] != 3 or len(self.anchors) == 0:
            raise ConfigError(f"scene {self.name}: anchors have shape {self.anchors.shape}; expected (M, 3)")
        if self.anchor_ids.shape != (len(self.anchors),):
            raise ConfigError(
                f"scene {self.name}: {len(self.anchor_ids)} ids for {len(self.anchors)} anchors"
            )

    @property
    def size_m(self) -> FloatArray:
        """(3,) float64, m: extent of the anchor bounding box."""
        return np.asarray(self.anchors.max(axis=0) - self.anchors.min(axis=0), dtype=np.float64)

    def true_ranges(self, positions: npt.ArrayLike) -> FloatArray:
        """Distances from positions ``(..., 3)`` (m) to every anchor: ``(..., M)`` (m)."""
        p = np.asarray(positions, dtype=np.float64)
        return np.asarray(np.linalg.norm(p[..., None, :] - self.anchors, axis=-1), dtype=np.float64)


def zhang_scene(environment: str | int | ZhangEnvironment) -> Scene:
    """The anchors of Environment0 (``0``/``"outdoor"``) or Environment1 (``1``/``"indoor"``), in metres."""
    env = ZhangEnvironment.parse(environment)
    anchors = np.asarray(ZHANG_ANCHORS_CM[env], dtype=np.float64).T / 100.0
    return Scene(name=f"zhang-{env.value}", anchors=anchors, anchor_ids=np.arange(1, 9, dtype=np.int64))


class ZhangFlight(Choice):
    """The four planned formation flights; each belongs to one environment."""

    __label__ = "Zhang flight"

    STRAIGHT = "straight"
    CLIMB = "climb"
    CIRCLE = "circle"
    DISPERSE = "disperse"

    @classmethod
    def normalise(cls, text: str) -> str:
        """Also accept the folder name ``Flying_straight``."""
        return text.strip().lower().removeprefix("flying_")

    @property
    def environment(self) -> ZhangEnvironment:
        """Straight and climb were flown outdoors, circle and disperse indoors."""
        if self in (ZhangFlight.STRAIGHT, ZhangFlight.CLIMB):
            return ZhangEnvironment.OUTDOOR
        return ZhangEnvironment.INDOOR

    @property
    def folder(self) -> str:
        """The dataset's folder name, e.g. ``"Flying_straight"``."""
        return f"Flying_{self.value}"


@cache
def _embedded() -> dict[str, FloatArray]:
    ref = resources.files("uwbswarm.sim").joinpath("data/zhang_planned.npz")
    with resources.as_file(ref) as path, np.load(path) as npz:
        return {name: np.asarray(npz[name], dtype=np.float64) for name in npz.files}


def planned_flight(flight: str | ZhangFlight, root: str | Path | None = None) -> FloatArray:
    """Planned positions of one flight.

    Parameters
    ----------
    flight : str or ZhangFlight
    root : path-like, optional
        A ``Data_set/`` folder to read ``Flying_path`` from (through :func:`uwbswarm.io.read_dataset`);
        default the copy shipped with the package.

    Returns
    -------
    (30, 7, 3) float64, m
        Axis 0 = trajectory point 1..30, axis 1 = UAV1..UAV7.
    """
    f = ZhangFlight.parse(flight)
    if root is None:
        return _embedded()[f.value].copy()
    from uwbswarm.io import read_dataset

    planned = read_dataset(root, static=False, strict=False).flight(f.value).planned_m
    if planned is None:
        raise DatasetError(f"{root}: no Flying_path for flight {f.folder}")
    return np.array(planned, dtype=np.float64)
