"""A bank of per-UAV constant-velocity EKFs, stepped together for every tag of a frame (the live path).

The filter of each UAV is the one of :class:`uwbswarm.tracking.ClusterEkf` with K = 1 (state ``[p; v]``
(6,), the CV model of :mod:`uwbswarm.tracking.models`, sequential scalar range updates with chi-square
gating); ``tests/tracking/test_tracking_bank.py`` checks that both give the same states. It is batched
over the tags because the UAVs' filters are independent and stepping the 30 tags of an ANCHOR_FRAME0 as
one set of (K, 6, 6) array operations costs a few hundred microseconds, against tens of milliseconds for
30 separate filter objects, which would break the 50 Hz real-time budget.

With the covariance split in 3x3 blocks ``P = [[A, B], [Bᵀ, C]]`` (position, cross, velocity), the
predict over ``dt`` is::

    p <- p + dt v
    F P Fᵀ = [[A + dt (B + Bᵀ) + dt² C,  B + dt C], [Bᵀ + dt C,  C]]
    P <- F P Fᵀ + Q,   Q = q [[dt³/3 I, dt²/2 I], [dt²/2 I, dt I]]

and the update with a range z to anchor a, batched over the tags that have it (an inter-UAV range to
another UAV j is the same update with j's predicted position as the anchor and its position variance along
u added to R, ``R = sigma² + uᵀ P_j u``: each node reports its own ranges, so each is used once)::

    u  = (p - a) / |p - a|          H = [uᵀ, 0]
    nu = z - |p - a|                innovation
    S  = H P Hᵀ + sigma²            innovation variance
    NIS = nu² / S                   gated at chi2.ppf(gate_prob, 1)
    K  = P Hᵀ / S;  x <- x + K nu;  P <- P - K (P Hᵀ)ᵀ
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.special import chdtri  # the chi-square quantile, without importing scipy.stats

from uwbswarm.errors import ConfigError
from uwbswarm.tracking.ekf import DEFAULT_GATE_PROB

__all__ = ["TrackBank", "TrackStep"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

_MIN_RANGE_M = 1e-9
# Initial velocity standard deviation of a new track, m/s (a UAV may already be moving).
_VELOCITY_SIGMA0 = 2.0
# Frames in a row with every range gated out after which a track is restarted (it has diverged).
_MAX_REJECTED_FRAMES = 5


@dataclass(frozen=True, slots=True)
class TrackStep:
    """The filtered states of the tags of one frame.

    Attributes
    ----------
    positions : (K, 3) float64, m
    velocities : (K, 3) float64, m/s
    covariance : (K, 3, 3) float64, m² (position block)
    accepted : (K,) int64
        Ranges used by each filter update (inside the gate).
    started : (K,) bool
        Tracks (re)started at this frame from the per-epoch fix.
    """

    positions: FloatArray
    velocities: FloatArray
    covariance: FloatArray
    accepted: IntArray
    started: BoolArray


class TrackBank:
    """One CV EKF per tag id, created on the tag's first usable fix.

    Parameters
    ----------
    anchors : (M, 3) float64, m
    sigma_m : float, m
        Range standard deviation (R = sigma²).
    accel_psd : float, m²/s³
        q of the CV model.
    max_gap_s : float, s
        A tag silent for longer starts a new track.
    gate_prob : float
        Chi-square gate probability of each range.
    """

    def __init__(
        self,
        anchors: npt.ArrayLike,
        sigma_m: float = 0.1,
        accel_psd: float = 1.0,
        max_gap_s: float = 2.0,
        gate_prob: float = DEFAULT_GATE_PROB,
    ) -> None:
        self.anchors = np.asarray(anchors, dtype=np.float64)
        if self.anchors.ndim != 2 or self.anchors.shape[1] != 3:
            raise ConfigError(f"anchors have shape {self.anchors.shape}; expected (M, 3)")
        if not 0.0 < gate_prob < 1.0:
            raise ConfigError(f"gate probability {gate_prob}; expected in (0, 1)")
        self.r = float(sigma_m) ** 2
        self.q = float(accel_psd)
        self.max_gap_s = float(max_gap_s)
        self.gate = float(chdtri(1, 1.0 - gate_prob))
        self._slot: dict[int, int] = {}
        self._x = np.zeros((0, 6))
        self._p = np.zeros((0, 6, 6))
        self._t = np.zeros(0)
        self._rejected = np.zeros(0, dtype=np.int64)

    def __len__(self) -> int:
        return len(self._slot)

    def _slots(self, tag_ids: IntArray) -> IntArray:
        slots = np.empty(len(tag_ids), dtype=np.int64)
        for i, tag in enumerate(tag_ids.tolist()):
            slot = self._slot.get(tag)
            if slot is None:
                slot = self._slot[tag] = len(self._slot)
                self._x = np.concatenate([self._x, np.full((1, 6), np.nan)])
                self._p = np.concatenate([self._p, np.full((1, 6, 6), np.nan)])
                self._t = np.append(self._t, np.nan)
                self._rejected = np.append(self._rejected, 0)
            slots[i] = slot
        return slots

    def _live(self, slots: IntArray, t: float) -> BoolArray:
        """Tracks that can be continued at ``t``: recent, not in the future, not diverged."""
        last = self._t[slots]
        recent = np.isfinite(last) & (t - last <= self.max_gap_s) & (t >= last)
        return recent & (self._rejected[slots] < _MAX_REJECTED_FRAMES)

    def predicted(self, tag_ids: IntArray, t: float) -> FloatArray | None:
        """(K, 3) positions predicted to ``t`` (NaN for tags without a live track); None if no tag has one."""
        if not self._slot:
            return None
        slots = np.array([self._slot.get(tag, -1) for tag in tag_ids.tolist()], dtype=np.int64)
        known = slots >= 0
        out = np.full((len(tag_ids), 3), np.nan)
        if not known.any():
            return None
        s = slots[known]
        live = self._live(s, t)
        dt = np.where(live, t - self._t[s], np.nan)[:, None]
        out[known] = self._x[s, :3] + dt * self._x[s, 3:]
        return out if np.isfinite(out).any() else None

    def _predict(self, s: IntArray, dt: FloatArray) -> None:
        x, p = self._x[s], self._p[s]
        d = dt[:, None, None]
        a, b, c = p[:, :3, :3], p[:, :3, 3:], p[:, 3:, 3:]
        eye = np.eye(3)
        bt = np.swapaxes(b, 1, 2)
        new = np.empty_like(p)
        new[:, :3, :3] = (
            a + d * (b + bt) + d * d * c + self.q * d**3 / 3.0 * eye
        )  # A + dt(B+Bᵀ) + dt²C + Q_pp
        new[:, :3, 3:] = b + d * c + self.q * d**2 / 2.0 * eye  # B + dt C + Q_pv
        new[:, 3:, :3] = bt + d * c + self.q * d**2 / 2.0 * eye  # Bᵀ + dt C + Q_vp
        new[:, 3:, 3:] = c + self.q * d * eye  # C + Q_vv
        x = x.copy()
        x[:, :3] += dt[:, None] * x[:, 3:]  # p <- p + dt v
        self._x[s] = x
        self._p[s] = 0.5 * (new + np.swapaxes(new, 1, 2))

    def _update(self, s: IntArray, ranges: FloatArray, use: BoolArray) -> IntArray:
        accepted = np.zeros(len(s), dtype=np.int64)
        x, p = self._x[s], self._p[s]
        z = np.where(use, ranges, 0.0)
        for m in np.flatnonzero(use.any(axis=0)).tolist():
            # Every tag goes through the same arithmetic; a tag without this range (or gated out) gets a zero
            # gain, which leaves its state unchanged, so no per-tag indexing is needed.
            use_m = use[:, m]
            diff = x[:, :3] - self.anchors[m]
            dist = np.maximum(np.sqrt(np.einsum("ki,ki->k", diff, diff)), _MIN_RANGE_M)
            h = diff / dist[:, None]  # H = [uᵀ, 0]
            nu = np.where(use_m, z[:, m] - dist, 0.0)  # innovation (0 where unused)
            pht = np.matmul(p[:, :, :3], h[:, :, None])[:, :, 0]  # P Hᵀ (K, 6)
            var = np.einsum("ki,ki->k", h, pht[:, :3]) + self.r  # S = H P Hᵀ + R
            ok = use_m & (nu * nu <= self.gate * var)  # NIS = nu² / S inside the gate
            gain = pht * (ok / var)[:, None]  # K = P Hᵀ / S (0 where not used)
            x += gain * nu[:, None]  # x <- x + K nu
            p -= gain[:, :, None] * pht[:, None, :]  # P <- P - K (P Hᵀ)ᵀ
            accepted += ok
        self._x[s], self._p[s] = x, p
        return accepted

    def _update_peers(
        self,
        tag_ids: IntArray,
        slots: IntArray,
        live: BoolArray,
        t: float,
        peers: tuple[tuple[int, int, float], ...],
    ) -> IntArray:
        """Inter-UAV range updates of this frame's live tracks (few per frame: a plain loop)."""
        accepted = np.zeros(len(slots), dtype=np.int64)
        row_of = {int(tag): k for k, tag in enumerate(tag_ids.tolist()) if live[k]}
        for tag, other, z in peers:
            k = row_of.get(int(tag))
            j = self._slot.get(int(other))
            if k is None or j is None or int(other) == int(tag) or not self._live(np.array([j]), t)[0]:
                continue
            dt = t - self._t[j]
            xj, pj = self._x[j], self._p[j]
            anchor = xj[:3] + dt * xj[3:]  # the other UAV's position predicted to t
            # Its position covariance predicted to t (the A block of F P Fᵀ + Q).
            pa = (
                pj[:3, :3]
                + dt * (pj[:3, 3:] + pj[3:, :3])
                + dt * dt * pj[3:, 3:]
                + self.q * dt**3 / 3.0 * np.eye(3)
            )
            i = slots[k]
            x, p = self._x[i], self._p[i]
            diff = x[:3] - anchor
            dist = max(float(np.sqrt(diff @ diff)), _MIN_RANGE_M)
            h = diff / dist  # H = [uᵀ, 0]
            nu = z - dist  # innovation
            pht = p[:, :3] @ h  # P Hᵀ (6,)
            var = float(h @ pht[:3]) + self.r + float(h @ pa @ h)  # S = H P Hᵀ + sigma² + uᵀ P_j u
            if nu * nu > self.gate * var:
                continue  # outside the NIS gate
            gain = pht / var  # K = P Hᵀ / S
            self._x[i] = x + gain * nu  # x <- x + K nu
            self._p[i] = p - np.outer(gain, pht)  # P <- P - K (P Hᵀ)ᵀ
            accepted[k] += 1
        return accepted

    def step(
        self,
        tag_ids: IntArray,
        t: float,
        ranges: FloatArray,
        fix_positions: FloatArray,
        fix_covariance: FloatArray,
        use: BoolArray | None = None,
        peers: tuple[tuple[int, int, float], ...] = (),
    ) -> TrackStep:
        """Predict every tag's track to ``t`` and update it with its ranges; start tracks where needed.

        Parameters
        ----------
        tag_ids : (K,) int
        t : float, s
        ranges : (K, M) float64, m, NaN where missing
        fix_positions : (K, 3) float64, m
            Per-epoch fixes (NaN where none); a tag without a live track starts one from its fix.
        fix_covariance : (K, 3, 3) float64, m²
        use : (K, M) bool, optional
            Ranges the filter may use (default: every finite range), e.g. those the robust solver kept.
        peers : tuple of (tag id, other tag id, range m)
            Inter-UAV ranges; used for a tag of this frame with a live track when the other UAV has one too.
        """
        slots = self._slots(tag_ids)
        finite = np.isfinite(ranges)
        use = finite if use is None else use & finite
        live = self._live(slots, t)
        can_start = ~live & np.isfinite(fix_positions).all(axis=1)
        started = np.zeros(len(slots), dtype=bool)
        if can_start.any():
            s = slots[can_start]
            p0 = np.zeros((len(s), 6, 6))
            cov = fix_covariance[can_start]
            good = np.asarray(np.isfinite(cov).all(axis=(1, 2)), dtype=bool)
            p0[:, :3, :3] = np.where(good[:, None, None], cov, np.eye(3))
            p0[:, 3:, 3:] = _VELOCITY_SIGMA0**2 * np.eye(3)
            self._x[s] = np.concatenate([fix_positions[can_start], np.zeros((len(s), 3))], axis=1)
            self._p[s] = p0
            self._t[s] = t
            self._rejected[s] = 0
            started[can_start] = True
        accepted = np.zeros(len(slots), dtype=np.int64)
        if live.any():
            s = slots[live]
            self._predict(s, t - self._t[s])
            self._t[s] = t
            acc = self._update(s, ranges[live], use[live])
            accepted[live] = acc
            tried = use[live].sum(axis=1)
            self._rejected[s] = np.where((tried >= 4) & (acc == 0), self._rejected[s] + 1, 0)
            if peers:
                accepted += self._update_peers(tag_ids, slots, live, t, peers)
        accepted[started] = use[started].sum(axis=1)
        x = self._x[slots]
        known = live | started
        x[~known] = np.nan
        cov = self._p[slots, :3, :3].copy()
        cov[~known] = np.nan
        return TrackStep(x[:, :3], x[:, 3:], cov, accepted, started)
