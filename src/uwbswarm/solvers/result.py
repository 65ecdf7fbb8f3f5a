"""Fix results, status codes, and the input handling every solver shares.

Every solver takes anchors (M, 3) and ranges (..., M) (NaN, zero and negative ranges are missing) and
returns a :class:`FixResult` with the leading shape of the ranges. Internally the batch is flattened to
(B, M) and moved to an origin at the anchors' centroid (every method here is invariant to translation, and
centred coordinates keep ``|p|^2`` small in the linearised equations).

2-D mode (known height ``h``): the unknowns are x, y; a range then constrains
``|(x, y) - (a_x, a_y)|^2 + (h - a_z)^2``, so each anchor carries the constant offset ``(h - a_z)^2``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import BoolArray, FloatArray, IntArray
from uwbswarm.errors import GeometryError
from uwbswarm.estimate import DEFAULT_SIGMA_M, Estimates, Status
from uwbswarm.geometry import SigmaLike, range_sigma
from uwbswarm.solvers._elementwise import as3, masked_copy_kernel, valid_ranges_kernel
from uwbswarm.solvers._kernels import (
    GIVEN,
    INFORMATION,
    LINEAR,
    MIN_DIST,
    finish_kernel,
    model_distances_kernel,
)

__all__ = [
    "DEFAULT_SIGMA_M",
    "FixResult",
    "FixStatus",
    "IntArray",
    "Problem",
    "compiled_chunk",
    "finish",
    "finish_linear",
    "information_matrix",
    "model_distances",
    "prepare",
    "run_chunked",
]

#: Condition number of the normal matrix above which a fix is flagged ILL_CONDITIONED (the fix is kept).
ILL_CONDITIONED_LIMIT = 1e8


#: The status vocabulary of every estimator (:class:`uwbswarm.estimate.Status`); per-epoch fixes use
#: OK .. INCONSISTENT, the first that applies in the order of the codes.
FixStatus = Status


@dataclass(frozen=True, slots=True)
class FixResult:
    """Positions and their quality, batched over the leading axes of the ranges.

    Attributes
    ----------
    positions : (..., 3) float64, m
        NaN where no fix could be formed (see ``status``). In 2-D mode z equals the known height.
    covariance : (..., 3, 3) float64, m^2
        Estimated covariance of the fix (linear propagation for the linear methods, the inverse of
        ``J^T W J`` at the fix for the iterative ones). z rows/columns are 0 in 2-D mode.
    n_used : (...,) int64
        Ranges that entered the final fix.
    residuals : (..., M) float64, m
        Measured minus predicted range at the fix; NaN where the range was missing or excluded.
    iterations : (...,) int64
        Iterations (0 for closed forms).
    converged : (...,) bool
    status : (...,) int64
        :class:`~uwbswarm.estimate.Status` codes (OK .. INCONSISTENT).
    condition : (...,) float64
        2-norm condition number of the normal matrix solved.
    used : (..., M) bool
        Which ranges entered the final fix.
    cost : (...,) float64
        ``sum(residual^2 / sigma^2)`` over the ranges used (chi-square distributed with n_used - dims
        degrees of freedom for a correct model).
    method : str
        Name of the method that produced the fixes.
    """

    positions: FloatArray
    covariance: FloatArray
    n_used: IntArray
    residuals: FloatArray
    iterations: IntArray
    converged: BoolArray
    status: IntArray
    condition: FloatArray
    used: BoolArray
    cost: FloatArray
    method: str

    @property
    def sigma(self) -> FloatArray:
        """(..., 3) float64, m: square roots of the covariance diagonal."""
        return np.sqrt(np.diagonal(self.covariance, axis1=-2, axis2=-1))

    @property
    def ok(self) -> BoolArray:
        """(...,) bool: fixes with a finite position (status OK, COPLANAR_AMBIGUOUS or ILL_CONDITIONED...)."""
        return np.asarray(np.isfinite(self.positions).all(axis=-1), dtype=bool)

    def to_estimates(
        self, times: npt.ArrayLike, tag_ids: npt.ArrayLike | None = None, key: str = "epoch"
    ) -> Estimates:
        """The fixes of (N, K, M) ranges (or (N, M): one tag) as the estimate contract's :class:`Estimates`.

        Parameters
        ----------
        times : (N,) float
            Epochs or seconds of the first axis (``key`` says which).
        tag_ids : (K,) int, optional
            Default 1..K.
        """
        pos = self.positions if self.positions.ndim == 3 else self.positions[:, None]
        n, k = pos.shape[:2]
        lead = (n, k)
        ids = np.arange(1, k + 1) if tag_ids is None else np.asarray(tag_ids, dtype=np.int64)
        return Estimates(
            key,
            np.asarray(times, dtype=np.float64),
            ids,
            pos,
            self.covariance.reshape(*lead, 3, 3),
            self.n_used.reshape(lead).astype(np.int64),
            self.status.reshape(lead).astype(np.int64),
            method=self.method,
        )


@dataclass(slots=True)
class Problem:
    """A flattened batch in centred coordinates (internal to the solvers).

    Attributes
    ----------
    anchors : (M, 3) float64, m, centred (``anchors_world - origin``)
    origin : (3,) float64, m
    lead : tuple
        Leading shape of the input ranges.
    d : (B, M) float64, m, NaN where missing
    valid : (B, M) bool
    sigma : (B, M) float64, m
        NaN where a given sigma is NaN; a scalar sigma is a read-only zero-stride view.
    dims : int
        3, or 2 in known-height mode.
    height : float or None
        Known height (world z, m) in 2-D mode.
    a : (M, dims) float64
        Anchor coordinates the unknowns see (x, y in 2-D).
    offset : (M,) float64, m^2
        Constant added to the squared distance (``(h - a_z)^2`` in 2-D, else 0).
    """

    anchors: FloatArray
    origin: FloatArray
    lead: tuple[int, ...]
    d: FloatArray
    valid: BoolArray
    sigma: FloatArray
    dims: int
    height: float | None
    a: FloatArray
    offset: FloatArray

    @property
    def b(self) -> int:
        """Number of fixes in the batch."""
        return int(self.d.shape[0])

    @property
    def m(self) -> int:
        """Number of anchors."""
        return int(self.anchors.shape[0])

    def weights(self) -> FloatArray:
        """(B, M) ``1 / sigma^2`` with 0 where missing."""
        s = self.sigma
        if s.size and s.strides == (0, 0):  # scalar sigma
            return np.where(self.valid, 1.0 / float(s.flat[0]) ** 2, 0.0)
        if self.valid.all():
            return 1.0 / (s * s)
        s = np.where(self.valid, s, 1.0)
        return np.where(self.valid, 1.0 / (s * s), 0.0)

    @property
    def at(self) -> FloatArray:
        """(3, M) anchor coordinates the unknowns see, one row per axis (z row 0 in 2-D mode)."""
        out = np.zeros((3, self.m))
        out[: self.dims] = self.a.T
        return out

    def rows(self, sl: slice | npt.NDArray[np.int64]) -> Problem:
        """The sub-batch of the fixes ``sl`` (flat lead)."""
        d = self.d[sl]
        return Problem(
            self.anchors,
            self.origin,
            (d.shape[0],),
            d,
            self.valid[sl],
            self.sigma[sl],
            self.dims,
            self.height,
            self.a,
            self.offset,
        )

    def to_world(self, x: FloatArray) -> FloatArray:
        """(B, dims) internal unknowns to (B, 3) world positions."""
        if self.dims == 3:
            return x + self.origin
        z = np.full((x.shape[0], 1), self.height if self.height is not None else np.nan)
        return np.concatenate([x + self.origin[:2], z], axis=1)

    def from_world(self, p: FloatArray) -> FloatArray:
        """(B, 3) world positions to (B, dims) internal unknowns."""
        return (p - self.origin)[:, : self.dims]


def _check_anchors(anchors: npt.ArrayLike) -> FloatArray:
    a = np.asarray(anchors, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] == 0:
        raise GeometryError(f"anchors have shape {a.shape}; expected (M, 3) with M >= 1, in metres")
    if not np.isfinite(a).all():
        row = int(np.flatnonzero(~np.isfinite(a).all(axis=1))[0])
        raise GeometryError(f"anchor {row} has a non-finite coordinate {a[row].tolist()}")
    return a


def prepare(
    anchors: npt.ArrayLike,
    ranges: npt.ArrayLike,
    sigma: SigmaLike | None = None,
    height: float | None = None,
) -> Problem:
    """Validate and flatten solver inputs.

    Parameters
    ----------
    anchors : (M, 3) float, m
    ranges : (..., M) float, m
        NaN, 0 and negative values are missing.
    sigma : float, array_like or callable sigma(d), m, optional
        Range standard deviation (default :data:`DEFAULT_SIGMA_M`); an array broadcasts against ranges; a
        callable is evaluated at the measured ranges; NaN sigma marks the range missing.
    height : float, optional
        Known height (m): 2-D mode.

    Raises
    ------
    GeometryError
        Wrong shapes, non-finite anchors, non-positive sigma.
    """
    a = _check_anchors(anchors)
    r = np.asarray(ranges, dtype=np.float64)
    m = a.shape[0]
    if r.ndim < 1 or r.shape[-1] != m:
        raise GeometryError(f"ranges have shape {r.shape}; expected (..., {m}) for {m} anchors")
    lead = r.shape[:-1]
    d = np.ascontiguousarray(r.reshape(-1, m))
    valid = np.empty(d.shape, dtype=bool)
    if valid_ranges_kernel(d, valid):  # some range is NaN, inf, 0 or negative: missing
        clean = np.empty_like(d)
        masked_copy_kernel(d, valid, clean)
        d = clean
    s = range_sigma(DEFAULT_SIGMA_M if sigma is None else sigma, r)
    # A scalar sigma stays a zero-stride (B, M) view: nothing per range to store or check.
    scalar = s.strides == (0,) * s.ndim
    s = s.reshape(-1, m) if scalar else np.ascontiguousarray(s.reshape(-1, m))
    finite_sigma = bool(np.isfinite(s.flat[0])) if scalar and s.size else bool(np.isfinite(s).all())
    if not finite_sigma:  # NaN sigma marks a range missing
        valid &= np.isfinite(s)
        d = np.where(valid, d, np.nan)
        s = np.where(valid, s, np.nan)
    origin = a.mean(axis=0)
    ac = a - origin
    if height is not None:
        h = float(height)
        if not np.isfinite(h):
            raise GeometryError(f"height must be finite (m); got {height!r}")
        dz = (h - a[:, 2]) ** 2
        return Problem(ac, origin, lead, d, valid, s, 2, h, ac[:, :2].copy(), dz)
    return Problem(ac, origin, lead, d, valid, s, 3, None, ac, np.zeros(m))


def model_distances(prob: Problem, x: FloatArray) -> FloatArray:
    """(B, M) distances from internal unknowns (B, dims) to every anchor."""
    out = np.empty((x.shape[0], prob.m))
    model_distances_kernel(prob.at, prob.offset, as3(x), out)
    return out


def information_matrix(prob: Problem, x: FloatArray, w: FloatArray, dist: FloatArray) -> FloatArray:
    """``J^T W J = sum_i w_i u_i u_i^T`` at x, batched.

    Parameters
    ----------
    x : (B, dims) internal unknowns
    w : (B, M) weights (0 where unused)
    dist : (B, M) model distances at x

    Returns
    -------
    (B, dims, dims) float64

    Notes
    -----
    Expanded as ``S0 x x^T - x S1^T - S1 x^T + S2`` with ``S0 = sum q``, ``S1 = sum q a``,
    ``S2 = sum q a a^T`` and ``q = w / dist^2``, so the batch reduces with two small matrix products instead
    of a (B, M, dims, dims) temporary.
    """
    dims = prob.dims
    q = np.maximum(dist, MIN_DIST)
    q *= q
    np.divide(w, q, out=q)  # w / dist^2
    ii, jj = np.triu_indices(dims)
    # One matrix product gives S0 = sum q, S1 = sum q a and the upper triangle of S2 = sum q a a^T.
    basis = np.concatenate([np.ones((prob.m, 1)), prob.a, prob.a[:, ii] * prob.a[:, jj]], axis=1)
    sums = basis.T @ q.T  # (1 + dims + n_upper, B): contiguous rows for the per-entry arithmetic below
    s0, s1, s2 = sums[0], sums[1 : 1 + dims], sums[1 + dims :]
    xt = np.ascontiguousarray(x.T)
    out = np.empty((x.shape[0], dims, dims))
    for k, (i, j) in enumerate(zip(ii, jj, strict=True)):
        xi, xj = xt[i], xt[j]
        entry = s0 * xi
        entry *= xj
        entry -= xi * s1[j]
        entry -= s1[i] * xj
        entry += s2[k]
        out[:, i, j] = entry
        out[:, j, i] = entry
    return out


def finish(
    prob: Problem,
    x: FloatArray,
    used: BoolArray,
    status: IntArray,
    method: str,
    covariance: FloatArray | None = None,
    condition: FloatArray | None = None,
    iterations: IntArray | None = None,
    converged: BoolArray | None = None,
) -> FixResult:
    """Residuals, covariance, condition and status at the final internal unknowns; reshape to ``lead``.

    Parameters
    ----------
    x : (B, dims) internal unknowns (NaN rows for failed fixes)
    used : (B, M) bool
    status : (B,) int64, codes set by the method (OK where nothing went wrong)
    covariance : (B, dims, dims), optional
        Default ``(J^T W J)^{-1}`` at x with W = 1 / sigma^2 on the used ranges; rows that are NaN get that
        default. In 3-D the array is completed in place and returned in the result.
    condition : (B,), optional
        Default the condition number of ``J^T W J``.
    """
    from uwbswarm.geometry import inv_sym

    b, dims = prob.b, prob.dims
    mode = INFORMATION if covariance is None or condition is None else GIVEN
    if mode == INFORMATION:
        cov3 = np.empty((b, 3, 3))
    elif dims == 3 and covariance is not None:
        cov3 = covariance  # the caller's fresh array, completed in place below
    else:
        cov3 = np.zeros((b, 3, 3))
    out = _run_finish(prob, as3(x), used, mode, cov3)
    failed = np.isnan(out.positions[:, 0])
    if condition is None:
        condition = out.condition
    if covariance is not None:
        given = ~np.isnan(covariance[:, 0, 0])  # a row to recompute is NaN throughout
        if mode == INFORMATION:
            cov3[given, :dims, :dims] = covariance[given]
        else:
            if cov3 is not covariance:
                cov3[:, :dims, :dims] = covariance
            need = np.flatnonzero(~failed & ~given)
            if len(need):  # e.g. coplanar linear fixes: (J^T W J)^-1 at the fix instead
                dist = model_distances(prob, x[need])
                s = np.where(used[need], prob.sigma[need], 1.0)
                w = np.where(used[need], 1.0 / (s * s), 0.0)
                cov3[need, :dims, :dims] = inv_sym(information_matrix(prob, x[need], w, dist))[0]
        cov3[failed] = np.nan
    return _assemble(prob, out, used, status, condition, method, iterations, converged)


def finish_linear(
    prob: Problem,
    maps: tuple[FloatArray, FloatArray, FloatArray, IntArray],
    status: IntArray,
    condition: FloatArray,
    method: str,
) -> FixResult:
    """:func:`finish` for fixes that a per-pattern linear map gives, formed in the same pass.

    Parameters
    ----------
    maps : (lw (P, dims, M), qw (P, dims), lo (P, 6, M), pattern (B,))
        ``x = lw[p] (d^2 - offset) + qw[p]``; its covariance is propagated from ``var(d^2)`` with the
        outer products ``lo`` (``_kernels.outer_products``).
    status, condition : (B,)
        Final codes (ILL_CONDITIONED already set from ``condition``) and condition numbers.
    """
    out = _run_finish(prob, np.empty((0, 3)), prob.valid, LINEAR, np.empty((prob.b, 3, 3)), maps)
    return _assemble(prob, out, prob.valid, status, condition, method, None, None, judged=True)


@dataclass(slots=True)
class _Finished:
    positions: FloatArray
    residuals: FloatArray
    cost: FloatArray
    n_used: IntArray
    covariance: FloatArray
    condition: FloatArray


def _run_finish(
    prob: Problem,
    xs: FloatArray,
    used: BoolArray,
    mode: int,
    cov3: FloatArray,
    maps: tuple[FloatArray, FloatArray, FloatArray, IntArray] | None = None,
) -> _Finished:
    b = prob.b
    out = _Finished(
        positions=np.empty((b, 3)),
        residuals=np.empty((b, prob.m)),
        cost=np.empty(b),
        n_used=np.empty(b, dtype=np.int64),
        covariance=cov3,
        condition=np.empty(b if mode == INFORMATION else 0),
    )
    none = np.empty((0, 0, 0))
    lin = maps if maps is not None else (none, np.empty((0, 0)), none, np.empty(0, dtype=np.int64))
    height = np.nan if prob.height is None else prob.height
    finish_kernel(
        *(prob.at, prob.offset, prob.origin, height, prob.dims, prob.d, prob.sigma, used, xs, mode, lin),
        *(out.positions, out.residuals, out.cost, out.n_used, out.covariance, out.condition),
    )
    return out


def _assemble(
    prob: Problem,
    out: _Finished,
    used: BoolArray,
    status: IntArray,
    condition: FloatArray,
    method: str,
    iterations: IntArray | None,
    converged: BoolArray | None,
    judged: bool = False,
) -> FixResult:
    """The result arrays; ``judged``: ``status`` already carries ILL_CONDITIONED (it is not copied)."""
    b, m, lead = prob.b, prob.m, prob.lead
    failed = np.isnan(out.positions[:, 0])
    if not judged:
        status = status.astype(np.int64)  # a copy
        status[(status == FixStatus.OK) & ~(condition <= ILL_CONDITIONED_LIMIT)] = FixStatus.ILL_CONDITIONED
    return FixResult(
        positions=out.positions.reshape(*lead, 3),
        covariance=out.covariance.reshape(*lead, 3, 3),
        n_used=out.n_used.reshape(lead),
        residuals=out.residuals.reshape(*lead, m),
        iterations=(np.zeros(b, np.int64) if iterations is None else iterations).reshape(lead),
        converged=(~failed if converged is None else converged & ~failed).reshape(lead),
        status=status.reshape(lead),
        condition=condition.reshape(lead),
        used=used.reshape(*lead, m),
        cost=out.cost.reshape(lead),
        method=method,
    )


#: Fixes processed per chunk: small enough that the (chunk, M) temporaries stay in the CPU cache.
CHUNK = 16384


#: Up to this many anchors (2^12 = 4096 range patterns) the linear methods use one map per pattern, which the
#: compiled loops apply without temporaries.
COMPILED_MAX_ANCHORS = 12


def compiled_chunk(prob: Problem) -> int:
    """Chunk size for the methods whose work is in the compiled loops: the whole batch (they need no
    temporaries) up to :data:`COMPILED_MAX_ANCHORS` anchors, else :data:`CHUNK` for the NumPy steps."""
    return max(prob.b, 1) if prob.m <= COMPILED_MAX_ANCHORS else CHUNK


def run_chunked(prob: Problem, fn: Callable[[Problem], FixResult], chunk: int = CHUNK) -> FixResult:
    """Apply ``fn`` to consecutive sub-batches of a flat problem; one result with ``prob.lead``."""
    if prob.b <= chunk:
        return fn(prob)  # already shaped to prob.lead
    parts = [fn(prob.rows(slice(i, i + chunk))) for i in range(0, prob.b, chunk)]
    lead, m = prob.lead, prob.m

    def cat(name: str, tail: tuple[int, ...]) -> npt.NDArray[Any]:
        arrays = [getattr(p, name) for p in parts]
        out = arrays[0] if len(arrays) == 1 else np.concatenate(arrays, axis=0)
        return out.reshape(lead + tail)

    return FixResult(
        positions=cat("positions", (3,)),
        covariance=cat("covariance", (3, 3)),
        n_used=cat("n_used", ()),
        residuals=cat("residuals", (m,)),
        iterations=cat("iterations", ()),
        converged=cat("converged", ()),
        status=cat("status", ()),
        condition=cat("condition", ()),
        used=cat("used", (m,)),
        cost=cat("cost", ()),
        method=parts[0].method,
    )
