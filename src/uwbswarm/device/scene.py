"""The emulator's built-in moving scene: a few tags flying smooth loops inside eight anchors.

The default anchors are the outdoor box of Zhang et al. (2025): a rectangle of 18 m by 12 m on the ground
and the same rectangle 7.9 m up, anchor order A0..A3 on the ground counter-clockwise from the origin, then
A4..A7 above them. Each tag flies a closed loop: an ellipse in the horizontal plane around the box centre
with a gentle vertical wave,

    p_k(t) = c + (s_k a_x cos(w t + phi_k),  s_k a_y sin(w t + phi_k),  a_z sin(3 (w t + phi_k)))

where ``phi_k = 2 pi k / K`` spaces the tags evenly along the loop and ``s_k`` alternates between an outer
and an inner ring so that up to 30 tags stay well apart. The loop stays ``margin_m`` inside the box. Ranges
are the Euclidean distances plus independent Gaussian noise drawn from the caller's
:class:`numpy.random.Generator`; quantisation to the wire's resolution is left to the frame encoder.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray
from uwbswarm.errors import ConfigError

__all__ = ["MAX_TAGS", "ZHANG_OUTDOOR_ANCHORS_M", "MovingScene"]

#: ANCHOR_FRAME0 carries at most 30 tag blocks, so the scene holds at most 30 tags.
MAX_TAGS = 30

#: The eight anchors of the Zhang et al. (2025) outdoor box, shape (8, 3), metres (local ENU).
ZHANG_OUTDOOR_ANCHORS_M: FloatArray = np.array(
    [
        [0.0, 0.0, 0.0],
        [18.0, 0.0, 0.0],
        [18.0, 12.0, 0.0],
        [0.0, 12.0, 0.0],
        [0.0, 0.0, 7.9],
        [18.0, 0.0, 7.9],
        [18.0, 12.0, 7.9],
        [0.0, 12.0, 7.9],
    ]
)
ZHANG_OUTDOOR_ANCHORS_M.setflags(write=False)

# Inner ring radius as a fraction of the outer one (odd tags fly the inner ring).
_INNER_RING = 0.55


@dataclass(frozen=True, slots=True)
class MovingScene:
    """Tags flying closed loops among fixed anchors.

    Parameters
    ----------
    n_tags : int
        Number of tags K, 1 to 30.
    anchors_m : ndarray, shape (M, 3), metres
        Anchor positions; M is 8 for every NLink frame this scene feeds.
    noise_std_m : float, metres
        Standard deviation of the Gaussian range noise.
    period_s : float, seconds
        Time for one loop.
    margin_m : float, metres
        Clearance between the loops and the anchors' bounding box.
    """

    n_tags: int = 4
    anchors_m: FloatArray = field(default_factory=lambda: ZHANG_OUTDOOR_ANCHORS_M.copy())
    noise_std_m: float = 0.05
    period_s: float = 40.0
    margin_m: float = 1.0

    def __post_init__(self) -> None:
        if not 1 <= self.n_tags <= MAX_TAGS:
            raise ConfigError(f"scene n_tags is {self.n_tags}; expected 1 to {MAX_TAGS}")
        anchors = np.asarray(self.anchors_m, dtype=np.float64)
        if anchors.ndim != 2 or anchors.shape[1] != 3 or anchors.shape[0] < 1:
            raise ConfigError(f"scene anchors_m has shape {anchors.shape}; expected (M, 3) with M >= 1")
        if not np.all(np.isfinite(anchors)):
            raise ConfigError("scene anchors_m holds non-finite coordinates")
        if not (self.noise_std_m >= 0.0 and np.isfinite(self.noise_std_m)):
            raise ConfigError(f"scene noise_std_m is {self.noise_std_m}; expected a finite value >= 0")
        if not self.period_s > 0.0:
            raise ConfigError(f"scene period_s is {self.period_s}; expected > 0")
        span = anchors.max(axis=0) - anchors.min(axis=0)
        if np.any(span[:2] <= 2.0 * self.margin_m):
            raise ConfigError(
                f"scene anchors span {span[0]:.2f} m x {span[1]:.2f} m horizontally, too small for a "
                f"margin of {self.margin_m} m"
            )
        anchors = anchors.copy()
        anchors.setflags(write=False)
        object.__setattr__(self, "anchors_m", anchors)

    @property
    def n_anchors(self) -> int:
        """Number of anchors M."""
        return int(self.anchors_m.shape[0])

    def _loop(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Centre (3,), semi-axes (3,), per-tag ring scale (K,) and phase (K,) of the loops."""
        lo = self.anchors_m.min(axis=0) + self.margin_m
        hi = self.anchors_m.max(axis=0) - self.margin_m
        centre = (lo + hi) / 2.0
        half = (hi - lo) / 2.0
        # A flat anchor set (all z equal) still gets a 1 m high flight band above it.
        if half[2] <= 0.0:
            centre[2] = self.anchors_m[:, 2].max() + 1.5
            half[2] = 0.5
        k = np.arange(self.n_tags)
        scale = np.where(k % 2 == 0, 1.0, _INNER_RING)
        phase = 2.0 * np.pi * k / self.n_tags
        # Vertical wave at 60 % of the band so the tags never touch the floor or the roof margin.
        semi = np.array([half[0], half[1], 0.6 * half[2]])
        return centre, semi, scale, phase

    def positions(self, t_s: npt.ArrayLike) -> FloatArray:
        """True tag positions.

        Parameters
        ----------
        t_s : array_like, shape (N,), seconds

        Returns
        -------
        ndarray, shape (N, K, 3), metres
        """
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        centre, semi, scale, phase = self._loop()
        theta = 2.0 * np.pi / self.period_s * t[:, None] + phase[None, :]  # (N, K)
        pos = np.empty((t.size, self.n_tags, 3))
        pos[..., 0] = centre[0] + semi[0] * scale * np.cos(theta)
        pos[..., 1] = centre[1] + semi[1] * scale * np.sin(theta)
        pos[..., 2] = centre[2] + semi[2] * np.sin(3.0 * theta)
        return pos

    def velocities(self, t_s: npt.ArrayLike) -> FloatArray:
        """True tag velocities (the time derivative of :meth:`positions`).

        Parameters
        ----------
        t_s : array_like, shape (N,), seconds

        Returns
        -------
        ndarray, shape (N, K, 3), metres per second
        """
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        _, semi, scale, phase = self._loop()
        w = 2.0 * np.pi / self.period_s
        theta = w * t[:, None] + phase[None, :]
        vel = np.empty((t.size, self.n_tags, 3))
        vel[..., 0] = -w * semi[0] * scale * np.sin(theta)
        vel[..., 1] = w * semi[1] * scale * np.cos(theta)
        vel[..., 2] = 3.0 * w * semi[2] * np.cos(3.0 * theta)
        return vel

    def true_ranges(self, t_s: npt.ArrayLike) -> FloatArray:
        """Noise-free tag-to-anchor distances.

        Parameters
        ----------
        t_s : array_like, shape (N,), seconds

        Returns
        -------
        ndarray, shape (N, K, M), metres
        """
        pos = self.positions(t_s)
        diff = pos[:, :, None, :] - self.anchors_m[None, None, :, :]
        out: FloatArray = np.linalg.norm(diff, axis=-1)
        return out

    def measure(self, t_s: npt.ArrayLike, rng: np.random.Generator) -> FloatArray:
        """Noisy ranges: :meth:`true_ranges` plus N(0, ``noise_std_m``**2), clipped at zero.

        Parameters
        ----------
        t_s : array_like, shape (N,), seconds
        rng : numpy.random.Generator
            Source of the noise.

        Returns
        -------
        ndarray, shape (N, K, M), metres
        """
        true = self.true_ranges(t_s)
        noisy: FloatArray = np.maximum(true + rng.normal(0.0, self.noise_std_m, size=true.shape), 0.0)
        return noisy
