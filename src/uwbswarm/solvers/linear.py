"""Closed-form range positioning: LLS, the Zhang anchor-referenced LLS, WLS and a constrained two-step WLS.

Squaring ``|p - a_i| = d_i`` gives one linear equation per anchor in the unknowns ``phi = [p, R]`` with
``R = |p|^2`` (Zhang et al. 2025, Eqs. 1-7):

    -2 a_i^T p + R = d_i^2 - |a_i|^2            (row i of Gamma phi = H)

* :func:`solve_lls` solves it by ordinary least squares, ``phi = (Gamma^T Gamma)^{-1} Gamma^T H`` (Eq. 7).
* :func:`solve_wls` weights row i by ``1 / d_i`` (Eqs. 8-9).
* :func:`solve_anchor_ref_lls` subtracts the first usable anchor's equation from the others, which removes R:
  ``2 (a_i - a_r)^T p = d_r^2 - d_i^2 + |a_i|^2 - |a_r|^2``, equal weights. With A1 at the origin (both Zhang
  environments) this is exactly the authors' Code_position.
* :func:`solve_closed_form` is a Chan/Ho-style two-step estimator: step 1 is the BLUE of ``phi`` with
  ``var(d_i^2) = 4 d_i^2 sigma_i^2 + 2 sigma_i^4`` and the bias ``E[d_i^2] = |p - a_i|^2 + sigma_i^2``
  removed; step 2 imposes ``R = |p|^2`` by the constrained correction
  ``phi_2 = phi_1 - C G^T (G C G^T)^{-1} g`` (``g = R - |p|^2``, ``G = dg/dphi``, relinearised twice), which
  is asymptotically efficient.

The equations are translation- and rotation-covariant, so each distinct pattern of available ranges is solved
in its anchors' principal frame (centroid origin). If those anchors are coplanar the out-of-plane unknown
drops out of the linear system: the in-plane part and R are solved and the out-of-plane coordinate is
``+sqrt(R - |in-plane|^2)`` on the side of the plane normal that points to +z (status COPLANAR_AMBIGUOUS; the
mirror image fits as well). With one fixed pattern (no missing ranges, equal weights) a batch is one
matrix product.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray
from uwbswarm.geometry import AnchorFrame, SigmaLike, anchor_frame
from uwbswarm.solvers._elementwise import lookup_kernel, pattern_codes_kernel
from uwbswarm.solvers._kernels import linear_map_kernel, outer_products
from uwbswarm.solvers.result import (
    ILL_CONDITIONED_LIMIT,
    FixResult,
    FixStatus,
    Problem,
    compiled_chunk,
    finish,
    finish_linear,
    prepare,
    run_chunked,
)

__all__ = [
    "linear_initial",
    "mask_patterns",
    "pattern_table",
    "solve_anchor_ref_lls",
    "solve_closed_form",
    "solve_lls",
    "solve_wls",
]

#: Above this many distinct range patterns the per-pattern pseudo-inverses cost more than per-fix normal
#: equations, and the unweighted methods switch to the per-fix path.
_MAX_PATTERNS = 4096

_AMBIGUOUS, _SINGULAR, _TOO_FEW = (
    int(s) for s in (FixStatus.COPLANAR_AMBIGUOUS, FixStatus.SINGULAR, FixStatus.TOO_FEW_RANGES)
)


def mask_patterns(valid: npt.NDArray[np.bool_]) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.int64]]:
    """Distinct rows of a (B, M) mask and the index of each row's pattern.

    Returns
    -------
    patterns : (P, M) bool
    inverse : (B,) int64
    """
    b, m = valid.shape
    if valid.all():
        return np.ones((1, m), dtype=bool), np.zeros(b, dtype=np.int64)
    if m <= 20:
        codes = np.empty(b, dtype=np.int64)
        seen = np.zeros(1 << m, dtype=bool)
        pattern_codes_kernel(valid, codes, seen)
        present = np.flatnonzero(seen)
        lut = np.full(1 << m, -1, dtype=np.int64)
        lut[present] = np.arange(len(present))
        pats = ((present[:, None] >> np.arange(m)) & 1).astype(bool)
        inverse = np.empty(b, dtype=np.int64)
        lookup_kernel(lut, codes, inverse)
        return pats, inverse
    pats, inverse = np.unique(valid, axis=0, return_inverse=True)
    return pats, inverse.reshape(-1).astype(np.int64)


def _squared(prob: Problem, bias_sigma: bool = False) -> FloatArray:
    """(B, M) ``d^2 - offset`` (minus ``sigma^2`` when removing the squaring bias), 0 where missing."""
    s = prob.d * prob.d - prob.offset
    if bias_sigma:
        s = s - prob.sigma * prob.sigma
    return np.where(prob.valid, s, 0.0)


def _var_squared(prob: Problem) -> FloatArray:
    """(B, M) variance of ``d^2``: ``4 d^2 sigma^2 + 2 sigma^4``; 0 where missing."""
    s2 = prob.sigma * prob.sigma
    return np.where(prob.valid, 4.0 * prob.d * prob.d * s2 + 2.0 * s2 * s2, 0.0)


def _pattern_status(
    prob: Problem, pats: npt.NDArray[np.bool_], rank: npt.NDArray[np.int64]
) -> npt.NDArray[np.int64]:
    n = pats.sum(axis=1)
    st = np.full(len(pats), int(FixStatus.OK), dtype=np.int64)
    st[rank == prob.dims - 1] = FixStatus.COPLANAR_AMBIGUOUS
    st[rank < prob.dims - 1] = FixStatus.SINGULAR
    st[n < prob.dims + 1] = FixStatus.TOO_FEW_RANGES
    return st


def _unweighted(prob: Problem, anchor_ref: bool, method: str) -> FixResult:
    """LLS or anchor-referenced LLS with one pseudo-inverse per range pattern."""
    patterns = mask_patterns(prob.valid)
    if len(patterns[0]) > _MAX_PATTERNS and not anchor_ref:
        return _weighted(prob, np.where(prob.valid, 1.0, 0.0), method, constrained=False)
    maps = _pattern_maps(prob, anchor_ref, patterns)
    if (maps.status == FixStatus.OK).all():  # every fix is the linear map of its ranges: one pass
        pattern = maps.inverse
        judged = np.where(maps.cond <= ILL_CONDITIONED_LIMIT, maps.status, int(FixStatus.ILL_CONDITIONED))
        status, cond = np.empty(prob.b, dtype=np.int64), np.empty(prob.b)
        lookup_kernel(judged, pattern, status)
        lookup_kernel(maps.cond, pattern, cond)
        return finish_linear(prob, (maps.lw, maps.qw, maps.lo, pattern), status, cond, method)
    x, status, cov, cond = _unweighted_core(prob, anchor_ref, with_covariance=True, maps=maps)
    bad = (status == FixStatus.TOO_FEW_RANGES) | (status == FixStatus.SINGULAR)
    used = prob.valid & ~bad[:, None] if bad.any() else prob.valid
    return finish(prob, x, used, status, method, covariance=cov, condition=cond)


@dataclass(frozen=True, slots=True)
class _PatternMaps:
    """One linear estimator per distinct range pattern (internal coordinates).

    ``lw`` (P, dims, M), ``qw`` (P, dims): ``x = lw (d^2 - offset) + qw``; ``lo`` (P, 6, M) the products
    of its rows (for the covariance); ``lx``, ``qx`` the same in the
    pattern's anchor frame with R as a last unknown; ``status``, ``cond`` (P,) per pattern; ``inverse``
    (B,) each fix's pattern.
    """

    patterns: npt.NDArray[np.bool_]
    inverse: npt.NDArray[np.int64]
    frame: AnchorFrame
    status: npt.NDArray[np.int64]
    lx: FloatArray
    qx: FloatArray
    lw: FloatArray
    qw: FloatArray
    lo: FloatArray
    cond: FloatArray


@dataclass(frozen=True, slots=True)
class _MapTable:
    """The per-pattern maps of one anchor geometry computed so far: row ``rows[code]`` of every array
    (the fields of :class:`_PatternMaps` but ``patterns`` and ``inverse``, and the frame's; the field order of
    :func:`_table_arrays` after ``rows`` and ``lut``)."""

    rows: dict[bytes, int]
    #: (2^M,) row of each pattern by its bit code (-1: not computed yet); None past _LUT_ANCHORS anchors.
    lut: npt.NDArray[np.int64] | None
    centroid: FloatArray
    axes: FloatArray
    singular_values: FloatArray
    rank: npt.NDArray[np.int64]
    status: npt.NDArray[np.int64]
    lx: FloatArray
    qx: FloatArray
    lw: FloatArray
    qw: FloatArray
    lo: FloatArray
    cond: FloatArray


#: Geometries of up to this many anchors also index their table by pattern bit code (a 2^M lookup table).
_LUT_ANCHORS = 12

#: Maps of recent anchor geometries (key: method, anchor coordinates), newest last. A robot calling the
#: solvers fix by fix meets the same few range patterns again and again; their pseudo-inverses and frames
#: (~0.5 ms per call) are computed once.
_MAP_TABLES: OrderedDict[tuple[bool, tuple[int, ...], bytes], _MapTable] = OrderedDict()
_MAX_GEOMETRIES = 16
_MAP_LOCK = threading.Lock()
#: A geometry's table starts again past this many patterns (M > 12 anchors can meet many).
_MAX_TABLE_ROWS = 8192


def _pattern_maps(
    prob: Problem,
    anchor_ref: bool,
    patterns: tuple[npt.NDArray[np.bool_], npt.NDArray[np.int64]] | None = None,
) -> _PatternMaps:
    """The maps of the batch's range patterns, from its anchor geometry's table (computing new ones)."""
    pats, inv = mask_patterns(prob.valid) if patterns is None else patterns
    table, sel = _table_rows(prob, anchor_ref, pats, inv)
    fr = AnchorFrame(table.centroid[sel], table.axes[sel], table.singular_values[sel], table.rank[sel])
    return _PatternMaps(
        pats,
        inv,
        fr,
        table.status[sel],
        table.lx[sel],
        table.qx[sel],
        table.lw[sel],
        table.qw[sel],
        table.lo[sel],
        table.cond[sel],
    )


def pattern_table(prob: Problem, valid: npt.NDArray[np.bool_]) -> tuple[_MapTable, npt.NDArray[np.int64]]:
    """The LLS map table of prob's anchor geometry and the row in it of each mask of ``valid`` (B, M).

    The maps :func:`linear_initial` uses, without gathering them per pattern (a compiled loop reads the
    table's ``lw``, ``qw``, ``lo`` and ``status`` rows directly); patterns not in the table are computed.
    Patterns the table holds are found by their bit codes (the exclusion asks this once per round).
    """
    key = _table_key(prob, False)
    table = _MAP_TABLES.get(key)
    if table is not None and table.lut is not None:
        rows = table.lut[valid @ (1 << np.arange(prob.m))]
        if (rows >= 0).all():
            with _MAP_LOCK:  # still the geometry used last (the table's LRU order)
                if key in _MAP_TABLES:
                    _MAP_TABLES.move_to_end(key)
            return table, rows
    pats, inv = mask_patterns(valid)
    table, sel = _table_rows(prob, False, pats, inv)
    return table, sel[inv]


def _table_key(prob: Problem, anchor_ref: bool) -> tuple[bool, tuple[int, ...], bytes]:
    return (anchor_ref, prob.a.shape, prob.a.tobytes())


def _table_rows(
    prob: Problem, anchor_ref: bool, pats: npt.NDArray[np.bool_], inv: npt.NDArray[np.int64]
) -> tuple[_MapTable, npt.NDArray[np.int64]]:
    """The anchor geometry's table, holding every pattern of pats (P, M), and each pattern's row in it."""
    key = _table_key(prob, anchor_ref)
    table = _MAP_TABLES.get(key)
    codes = [row.tobytes() for row in np.packbits(pats, axis=1)]
    if table is not None:
        with _MAP_LOCK:
            if key in _MAP_TABLES:
                _MAP_TABLES.move_to_end(key)
        missing = [i for i, c in enumerate(codes) if c not in table.rows]
    else:
        missing = list(range(len(codes)))
    if table is None or missing:
        restart = table is None or len(table.rows) + len(missing) > _MAX_TABLE_ROWS
        if restart:  # a new table must hold every pattern of the batch, the old ones too
            missing = list(range(len(codes)))
        new = _compute_pattern_maps(prob, anchor_ref, pats[missing], inv)
        fresh = [codes[i] for i in missing]
        if table is None or restart:
            table = _MapTable({}, None, *(np.empty((0, *a.shape[1:]), a.dtype) for a in _table_arrays(new)))
        start = len(table.rows)
        rows = dict(table.rows)
        rows.update((c, start + j) for j, c in enumerate(fresh))
        merged = (
            np.concatenate([old, a]) for old, a in zip(_table_arrays(table), _table_arrays(new), strict=True)
        )
        lut = None
        if prob.m <= _LUT_ANCHORS:
            lut = np.full(1 << prob.m, -1, dtype=np.int64) if table.lut is None else table.lut.copy()
            lut[pats[missing] @ (1 << np.arange(prob.m))] = start + np.arange(len(missing))
        table = _MapTable(rows, lut, *merged)
        with _MAP_LOCK:  # a table is replaced whole: a concurrent reader holds the old one or the new one
            _MAP_TABLES[key] = table
            while len(_MAP_TABLES) > _MAX_GEOMETRIES:
                _MAP_TABLES.popitem(last=False)
    return table, np.array([table.rows[c] for c in codes], dtype=np.int64)


def _table_arrays(t: _PatternMaps | _MapTable) -> tuple[npt.NDArray[Any], ...]:
    """The per-pattern arrays in :class:`_MapTable` field order."""
    f = t if isinstance(t, _MapTable) else t.frame
    return (f.centroid, f.axes, f.singular_values, f.rank, t.status, t.lx, t.qx, t.lw, t.qw, t.lo, t.cond)


def _compute_pattern_maps(
    prob: Problem, anchor_ref: bool, pats: npt.NDArray[np.bool_], inv: npt.NDArray[np.int64]
) -> _PatternMaps:
    dims, m = prob.dims, prob.m
    fr = anchor_frame(prob.a, pats)
    pst = _pattern_status(prob, pats, fr.rank)
    if anchor_ref:
        pst[pst == FixStatus.COPLANAR_AMBIGUOUS] = FixStatus.SINGULAR
    lx = np.zeros((len(pats), dims + 1, m))  # frame unknowns [X (dims), R] = lx @ s + qx
    qx = np.full((len(pats), dims + 1), np.nan)
    pcond = np.full(len(pats), np.nan)
    for k in np.flatnonzero(pst != FixStatus.TOO_FEW_RANGES):
        if pst[k] == FixStatus.SINGULAR:
            continue
        idx = np.flatnonzero(pats[k])
        ap = (prob.a[idx] - fr.centroid[k]) @ fr.axes[k].T
        sq = np.einsum("ij,ij->i", ap, ap)
        if anchor_ref:
            diff = 2.0 * (ap[1:] - ap[0])
            g = np.linalg.pinv(diff)  # (dims, n-1)
            dmat = np.zeros((len(idx) - 1, m))
            dmat[:, idx[0]] = 1.0
            dmat[np.arange(len(idx) - 1), idx[1:]] = -1.0
            lx[k, :dims] = g @ dmat
            qx[k, :dims] = g @ (sq[1:] - sq[0])
            qx[k, dims] = 0.0
            pcond[k] = np.linalg.cond(diff.T @ diff)
            continue
        free = dims if pst[k] == FixStatus.OK else dims - 1
        gam = np.concatenate([-2.0 * ap[:, :free], np.ones((len(idx), 1))], axis=1)
        g = np.linalg.pinv(gam)  # (free + 1, n)
        rows = [*range(free), dims]
        for j, row in enumerate(rows):
            lx[k, row, idx] = g[j]
        qx[k, rows] = -g @ sq
        if free < dims:
            qx[k, free:dims] = 0.0
        pcond[k] = np.linalg.cond(gam.T @ gam)
    # World map per pattern: x = c + V^T X[:dims] = L s + q.
    lw = np.ascontiguousarray(np.einsum("pji,pjm->pim", fr.axes, lx[:, :dims]))
    qw = np.nan_to_num(fr.centroid) + np.einsum("pji,pj->pi", fr.axes, qx[:, :dims])
    return _PatternMaps(pats, inv, fr, pst, lx, qx, lw, qw, outer_products(lw), pcond)


def _unweighted_core(
    prob: Problem,
    anchor_ref: bool,
    with_covariance: bool,
    patterns: tuple[npt.NDArray[np.bool_], npt.NDArray[np.int64]] | None = None,
    maps: _PatternMaps | None = None,
) -> tuple[FloatArray, npt.NDArray[np.int64], FloatArray | None, FloatArray]:
    """Internal fixes (B, dims), pattern status, covariance (None unless asked) and condition."""
    mp = _pattern_maps(prob, anchor_ref, patterns) if maps is None else maps
    dims, inv, pst, fr = prob.dims, mp.inverse, mp.status, mp.frame
    x = np.empty((prob.b, dims))
    cov: FloatArray | None = np.empty((prob.b, dims, dims)) if with_covariance else None
    linear_map_kernel(
        prob.d,
        prob.sigma,  # not read without the covariance (passed anyway: one compiled signature fewer)
        prob.offset,
        mp.lw,
        mp.qw,
        mp.lo,
        inv,
        with_covariance,
        x,
        x[:, :, None] if cov is None else cov,
    )
    status = pst[inv]
    # Plain ints: comparing an array with an IntEnum member costs ~3 us more (a small batch's LLS is ~50 us).
    if (pst == _AMBIGUOUS).any():
        amb = status == _AMBIGUOUS
        xf = (
            np.einsum("bm,bkm->bk", _squared(prob.rows(np.flatnonzero(amb))), mp.lx[inv[amb]])
            + mp.qx[inv[amb]]
        )
        inplane = xf[:, : dims - 1]
        xf[:, dims - 1] = np.sqrt(np.maximum(xf[:, dims] - np.einsum("bi,bi->b", inplane, inplane), 0.0))
        x[amb] = fr.centroid[inv[amb]] + np.einsum("bji,bj->bi", fr.axes[inv[amb]], xf[:, :dims])
        if cov is not None:
            cov[amb] = np.nan  # nonlinear in s: finish() falls back to (J^T W J)^-1
    if ((pst == _TOO_FEW) | (pst == _SINGULAR)).any():
        x[(status == _TOO_FEW) | (status == _SINGULAR)] = np.nan
    return x, status, cov, mp.cond[inv]


def _weighted(prob: Problem, w: FloatArray, method: str, constrained: bool) -> FixResult:
    """Per-fix weighted normal equations in each pattern's anchor frame; optional R = |p|^2 correction."""
    x, cov, cond, status = _weighted_core(prob, w, constrained)
    bad = (status == FixStatus.TOO_FEW_RANGES) | (status == FixStatus.SINGULAR)
    return finish(prob, x, prob.valid & ~bad[:, None], status, method, covariance=cov, condition=cond)


def _weighted_core(
    prob: Problem, w: FloatArray, constrained: bool
) -> tuple[FloatArray, FloatArray, FloatArray, npt.NDArray[np.int64]]:
    dims = prob.dims
    pats, inv = mask_patterns(prob.valid)
    fr = anchor_frame(prob.a, pats)
    status = _pattern_status(prob, pats, fr.rank)[inv]
    c = np.nan_to_num(fr.centroid)[inv]
    axes = fr.axes[inv]
    ap = np.einsum("bmj,bij->bmi", prob.a[None, :, :] - c[:, None, :], axes)  # (B, M, dims) frame coords
    amb = status == FixStatus.COPLANAR_AMBIGUOUS
    gam = np.concatenate([-2.0 * ap, np.ones((*ap.shape[:2], 1))], axis=2)  # (B, M, dims+1)
    gam[amb, :, dims - 1] = 0.0
    s = _squared(prob, bias_sigma=constrained)
    rhs = np.where(prob.valid, s - np.einsum("bmi,bmi->bm", ap, ap), 0.0)
    gw = gam * w[:, :, None]
    nmat = np.einsum("bmi,bmj->bij", gw, gam, optimize=True)
    nmat[amb, dims - 1, dims - 1] = 1.0
    bad = (status == FixStatus.TOO_FEW_RANGES) | (status == FixStatus.SINGULAR)
    nmat[bad] = np.eye(dims + 1)
    gmat = np.linalg.solve(nmat, np.swapaxes(gw, 1, 2))  # (B, dims+1, M): phi = gmat @ rhs
    phi = np.einsum("bkm,bm->bk", gmat, rhs)
    v = _var_squared(prob)
    cphi = np.einsum("bim,bm,bjm->bij", gmat, v, gmat, optimize=True)
    if constrained:
        # Step 2: min (phi - phi1)^T C^-1 (phi - phi1) s.t. R = |X|^2, by relinearised projection.
        full = ~amb & ~bad
        phi1, c1 = phi[full], cphi[full]
        cur = phi1.copy()
        for _ in range(2):
            gg = np.concatenate([-2.0 * cur[:, :dims], np.ones((len(cur), 1))], axis=1)  # dg/dphi
            gval = cur[:, dims] - np.einsum("bi,bi->b", cur[:, :dims], cur[:, :dims])
            resid = gval + np.einsum("bi,bi->b", gg, phi1 - cur)
            cg = np.einsum("bij,bj->bi", c1, gg)
            denom = np.einsum("bi,bi->b", gg, cg)
            with np.errstate(divide="ignore", invalid="ignore"):
                cur = phi1 - cg * (resid / denom)[:, None]
        proj = c1 - cg[:, :, None] * cg[:, None, :] / denom[:, None, None]
        phi[full] = cur
        cphi[full] = proj
    if amb.any():
        xi = phi[amb, : dims - 1]
        phi[amb, dims - 1] = np.sqrt(np.maximum(phi[amb, dims] - np.einsum("bi,bi->b", xi, xi), 0.0))
        cphi[amb] = np.nan
    x = c + np.einsum("bji,bj->bi", axes, phi[:, :dims])
    cov = np.einsum("bki,bkl,blj->bij", axes, cphi[:, :dims, :dims], axes, optimize=True)
    x[bad] = np.nan
    ev = np.linalg.eigvalsh(nmat)
    with np.errstate(divide="ignore", invalid="ignore"):
        cond = np.abs(ev).max(axis=1) / np.abs(ev).min(axis=1)
    cond[bad] = np.inf
    return x, cov, np.asarray(cond, dtype=np.float64), status


def linear_initial(prob: Problem) -> tuple[FloatArray, npt.NDArray[np.int64]]:
    """Internal (B, dims) closed-form starting points and their pattern status (for the iterative solvers)."""
    patterns = mask_patterns(prob.valid)
    if len(patterns[0]) > _MAX_PATTERNS:
        res = _unweighted(prob, anchor_ref=False, method="lls")
        status = res.status.reshape(-1).copy()
        status[status == FixStatus.ILL_CONDITIONED] = FixStatus.OK  # judged again at the final fix
        return prob.from_world(res.positions.reshape(-1, 3)), status
    x, status, _, _ = _unweighted_core(prob, anchor_ref=False, with_covariance=False, patterns=patterns)
    return x, status.copy()


def solve_lls(
    anchors: npt.ArrayLike,
    ranges: npt.ArrayLike,
    sigma: SigmaLike | None = None,
    height: float | None = None,
) -> FixResult:
    """Linearised least squares with ``R = |p|^2`` as a fourth unknown (Zhang et al. 2025, Eqs. 1-7).

    Parameters
    ----------
    anchors : (M, 3) float, m
    ranges : (..., M) float, m
        NaN, 0 and negative values are missing.
    sigma : float, array_like or callable sigma(d), m, optional
        Range noise, used only for the covariance (the method itself is unweighted). Default 0.1 m.
    height : float, optional
        Known height (m): solve x, y only (2-D mode; at least 3 ranges).

    Returns
    -------
    FixResult
        Covariance by linear propagation of ``var(d_i^2)`` through the least-squares map.
    """
    prob = prepare(anchors, ranges, sigma, height)
    return run_chunked(
        prob, lambda sub: _unweighted(sub, anchor_ref=False, method="lls"), compiled_chunk(prob)
    )


def solve_anchor_ref_lls(
    anchors: npt.ArrayLike,
    ranges: npt.ArrayLike,
    sigma: SigmaLike | None = None,
    height: float | None = None,
) -> FixResult:
    """Zhang et al.'s Code_position: every equation differenced against the first usable anchor.

    Parameters
    ----------
    anchors : (M, 3) float, m
    ranges : (..., M) float, m
        NaN, 0 and negative values are missing (the authors drop zero ranges).
    sigma : optional
        For the covariance only. Default 0.1 m.
    height : float, optional
        2-D mode.

    Returns
    -------
    FixResult
        Coplanar anchor subsets give SINGULAR here (the differenced system loses the out-of-plane axis).
    """
    prob = prepare(anchors, ranges, sigma, height)
    return run_chunked(
        prob, lambda sub: _unweighted(sub, anchor_ref=True, method="anchor-ref"), compiled_chunk(prob)
    )


def solve_wls(
    anchors: npt.ArrayLike,
    ranges: npt.ArrayLike,
    sigma: SigmaLike | None = None,
    height: float | None = None,
) -> FixResult:
    """Weighted linearised least squares with weights ``1 / d_i`` (Zhang et al. 2025, Eqs. 8-9).

    Parameters are those of :func:`solve_lls`; sigma enters only the covariance.
    """
    prob = prepare(anchors, ranges, sigma, height)

    def run(sub: Problem) -> FixResult:
        w = np.where(sub.valid, 1.0 / np.where(sub.valid, sub.d, 1.0), 0.0)
        return _weighted(sub, w, "wls", constrained=False)

    return run_chunked(prob, run)


def solve_closed_form(
    anchors: npt.ArrayLike,
    ranges: npt.ArrayLike,
    sigma: SigmaLike | None = None,
    height: float | None = None,
) -> FixResult:
    """Two-step constrained WLS (Chan/Ho style): BLUE of ``[p, R]`` then ``R = |p|^2`` imposed.

    Parameters
    ----------
    anchors : (M, 3) float, m
    ranges : (..., M) float, m
    sigma : float, array_like or callable sigma(d), m, optional
        Range noise: sets the weights ``1 / (4 d^2 sigma^2 + 2 sigma^4)`` and the squaring-bias correction.
        Default 0.1 m.
    height : float, optional
        2-D mode.

    Returns
    -------
    FixResult
        Covariance is the constrained step-2 covariance (the CRLB to first order).
    """
    prob = prepare(anchors, ranges, sigma, height)

    def run(sub: Problem) -> FixResult:
        v = _var_squared(sub)
        w = np.where(sub.valid, 1.0 / np.where(sub.valid, v, 1.0), 0.0)
        return _weighted(sub, w, "closed-form", constrained=True)

    return run_chunked(prob, run)
