"""Direct 3x3-block assembly of the normal equations ``H = J^T W J``, ``g = J^T W u`` of the cluster problem.

Written by hand instead of the sparse product ``J.T @ (W J)`` because the block pattern of ``H`` is fixed by
the links (one diagonal block per UAV, two off-diagonal blocks per inter-UAV range) and can be laid out once
per epoch; each iteration then only fills the (n_blocks, 3, 3) data array, about 3x faster than the generic
sparse product and what keeps 1,000 UAVs under 50 ms per epoch.

Per anchor range with gradient row ``g`` (3,) and weight ``w``: ``H_kk += w g g^T``. Per inter-UAV range
``i-j`` with row ``g`` for ``p_i`` (and ``-g`` for ``p_j``): ``H_ii += w g g^T``, ``H_jj += w g g^T``,
``H_ij = H_ji -= w g g^T``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

from uwbswarm.arrays import FloatArray, IntArray

if TYPE_CHECKING:
    from uwbswarm.coop.links import ClusterLinks

__all__ = ["NormalEquations"]

_MIN_RANGE_M = 1e-9


class NormalEquations:
    """Block layout of ``H`` for one set of links; fills it for given positions and weights.

    Parameters
    ----------
    anchors : (M, 3) float, m
    a_uav, a_anchor : (L_a,) int
    a_range, a_sigma : (L_a,) float, m
    i_uav, j_uav : (L_i,) int
    i_range, i_sigma : (L_i,) float, m
    n_uav : int
    """

    def __init__(
        self,
        anchors: FloatArray,
        a_uav: IntArray,
        a_anchor: IntArray,
        a_range: FloatArray,
        a_sigma: FloatArray,
        i_uav: IntArray,
        j_uav: IntArray,
        i_range: FloatArray,
        i_sigma: FloatArray,
        n_uav: int,
    ) -> None:
        self.n_uav = n_uav
        self._anchor_pos = anchors[a_anchor]
        self._a_uav, self._a_range, self._a_sigma = a_uav, a_range, a_sigma
        self._i_uav, self._j_uav, self._i_range, self._i_sigma = i_uav, j_uav, i_range, i_sigma
        brow = np.concatenate([np.arange(n_uav), i_uav, j_uav])
        bcol = np.concatenate([np.arange(n_uav), j_uav, i_uav])
        self._order = np.argsort(brow, kind="stable")
        self._rows = brow[self._order]
        self._indices = bcol[self._order]
        self._indptr = np.concatenate([[0], np.cumsum(np.bincount(brow, minlength=n_uav))])
        inverse = np.empty_like(self._order)
        inverse[self._order] = np.arange(self._order.size)
        self.diag_slot = inverse[:n_uav]
        # Flat bins of the diagonal-block entries (9 per UAV) and gradient entries (3 per UAV) that each
        # range adds to, anchor ranges then the inter-UAV ranges' i and j ends: one bincount per assembly.
        ends = np.concatenate([a_uav, i_uav, j_uav])
        self._bins9 = (ends[:, None] * 9 + np.arange(9)).ravel()
        self._bins3 = (ends[:, None] * 3 + np.arange(3)).ravel()

    @classmethod
    def from_links(cls, links: ClusterLinks) -> NormalEquations:
        """The normal equations of the ranges :func:`uwbswarm.coop.links.build_links` collected."""
        return cls(
            links.anchors,
            links.a_uav,
            links.a_anchor,
            links.a_range,
            links.a_sigma,
            links.i_uav,
            links.j_uav,
            links.i_range,
            links.i_sigma,
            links.n_uav,
        )

    def residuals(self, x: FloatArray) -> FloatArray:
        """Normalised residuals (L_a + L_i,) at ``x`` (K, 3) m, anchor ranges first."""
        da = x[self._a_uav] - self._anchor_pos
        di = x[self._i_uav] - x[self._j_uav]
        na = np.sqrt(np.einsum("li,li->l", da, da))
        ni = np.sqrt(np.einsum("li,li->l", di, di))
        return np.concatenate([(na - self._a_range) / self._a_sigma, (ni - self._i_range) / self._i_sigma])

    def gradients(self, x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Residuals ``u`` (L,) and the Jacobian rows ``ga`` (L_a, 3), ``gi`` (L_i, 3) (1/m) at ``x``."""
        da = x[self._a_uav] - self._anchor_pos
        na = np.maximum(np.sqrt(np.einsum("li,li->l", da, da)), _MIN_RANGE_M)
        di = x[self._i_uav] - x[self._j_uav]
        ni = np.maximum(np.sqrt(np.einsum("li,li->l", di, di)), _MIN_RANGE_M)
        u = np.concatenate([(na - self._a_range) / self._a_sigma, (ni - self._i_range) / self._i_sigma])
        return u, da / (na * self._a_sigma)[:, None], di / (ni * self._i_sigma)[:, None]

    def assemble(
        self, u: FloatArray, ga: FloatArray, gi: FloatArray, w: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """Block data of ``H`` (n_blocks, 3, 3) in BSR order and the gradient ``g = J^T W u`` (3K,)."""
        k_count = self.n_uav
        la = ga.shape[0]
        wa, wi = w[:la], w[la:]
        oa = (wa[:, None, None] * ga[:, :, None] * ga[:, None, :]).reshape(la, 9)
        oi = (wi[:, None, None] * gi[:, :, None] * gi[:, None, :]).reshape(gi.shape[0], 9)
        diag = np.bincount(self._bins9, np.concatenate([oa, oi, oi]).ravel(), 9 * k_count).reshape(k_count, 9)
        data = np.concatenate([diag, -oi, -oi]).reshape(-1, 3, 3)[self._order]
        ra = (wa * u[:la])[:, None] * ga
        ri = (wi * u[la:])[:, None] * gi
        grad = np.bincount(self._bins3, np.concatenate([ra, ri, -ri]).ravel(), 3 * k_count)
        return np.asarray(data, dtype=np.float64), np.asarray(grad, dtype=np.float64)

    def curvature(self, x: FloatArray, u: FloatArray, w: FloatArray) -> FloatArray:
        """Block data (n_blocks, 3, 3), in the layout of :meth:`assemble`, of the ranges' own curvature
        ``sum w u d²u/dx²`` at ``x``: the term Gauss-Newton leaves out of the cost's Hessian. For a range
        of length d along the unit vector e, ``d²u/dx² = (I - e e^T) / (sigma d)``; an inter-UAV range
        adds it to both ends' diagonal blocks and takes it from their two off-diagonal ones."""
        k_count = self.n_uav
        la = self._a_uav.size

        def blocks(diff: FloatArray, sigma: FloatArray, coef: FloatArray) -> FloatArray:
            d = np.maximum(np.sqrt(np.einsum("li,li->l", diff, diff)), _MIN_RANGE_M)
            e = diff / d[:, None]
            proj = np.eye(3)[None] - e[:, :, None] * e[:, None, :]
            return np.asarray((coef / (sigma * d))[:, None, None] * proj, dtype=np.float64)

        ca = blocks(x[self._a_uav] - self._anchor_pos, self._a_sigma, w[:la] * u[:la]).reshape(la, 9)
        ci = blocks(x[self._i_uav] - x[self._j_uav], self._i_sigma, w[la:] * u[la:]).reshape(-1, 9)
        diag = np.bincount(self._bins9, np.concatenate([ca, ci, ci]).ravel(), 9 * k_count).reshape(k_count, 9)
        data = np.concatenate([diag, -ci, -ci]).reshape(-1, 3, 3)[self._order]
        return np.asarray(data, dtype=np.float64)

    def dense(self, data: FloatArray) -> FloatArray:
        """``H`` as a dense (3K, 3K) array: for small clusters, where building and factorising a sparse
        matrix costs more than the whole dense solve."""
        n = self.n_uav
        out = np.zeros((n, n, 3, 3))
        np.add.at(out, (self._rows, self._indices), data)
        return out.transpose(0, 2, 1, 3).reshape(3 * n, 3 * n)

    def matrix(self, data: FloatArray) -> sp.bsr_matrix:
        """``H`` as a (3K, 3K) BSR matrix with 3x3 blocks (duplicate edges give duplicate blocks)."""
        k3 = 3 * self.n_uav
        return sp.bsr_matrix((data, self._indices, self._indptr), shape=(k3, k3))
