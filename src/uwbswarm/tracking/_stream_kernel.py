"""Compiled loops of the per-range tracker (:mod:`uwbswarm.tracking.stream`).

Written by hand with numba because the work is a long sequence of tiny dependent steps: a 6-state predict
and a scalar range update per range, in time order. NumPy would pay its call overhead (microseconds) on
every 6x6 operation, and no filtering library runs such a sequence of mixed-time events in compiled code;
this loop takes about a microsecond per range.

Events (arrays of length E, sorted by time; at equal times ranges come before outputs):

==========  =====================  ===================================================
kind        ``tag``, ``other``     meaning
==========  =====================  ===================================================
0 anchor    tag k, anchor index m  range ``z`` of tag k to anchor m, std ``sig``
1 inter     tag k, tag j           range ``z`` between tags k and j (both updated)
2 output    tag k, output row n    predict k to t and write row n of the output
==========  =====================  ===================================================

Per tag the loop keeps ``x`` (K, 6), ``P`` (K, 6, 6), the time of its state, the time of its last accepted
range, whether its track is live, consecutive gated ranges, and the counts since its last output; each tag
has its own process noise ``q`` (K,). Every range event leaves its normalised innovation squared and its
innovation variance S (``ev_nis``, ``ev_s``: the innovation likelihood that chooses q). A tag
whose track is not live starts when the loop reaches its pending start event (``pend``, set by the caller
with ``pend_x``/``pend_p``); at any other event of such a tag the loop returns the event index, so that the
caller can look for a start (a windowed fix) and call again from there; it also returns at a tag's
``retry`` event (the caller's next try of a cooperative start). A start from a windowed fix skips
the range of its event (the fix holds it); a start from a prior (``pend_prior``, a known position) does not.

Smoothing records a node after every event that touches a tag: its filtered state and covariance, its
time and its predecessor in the tag's chain (-1 at a start). The RTS pass runs over the nodes backwards.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numpy as np
from numba import njit

from uwbswarm.arrays import Arr

_F = TypeVar("_F", bound=Callable[..., Any])
#: numba.njit with the options of these loops (compiled once, cached on disk), typed as the identity.
_jit = cast(Callable[[_F], _F], njit(cache=True, nogil=True, error_model="numpy"))


__all__ = ["EV_ANCHOR", "EV_INTER", "EV_OUTPUT", "rts_nodes", "run_events"]

EV_ANCHOR = 0
EV_INTER = 1
EV_OUTPUT = 2

# Status codes written by the loop (uwbswarm.estimate.Status: numba needs plain integers).
_OK, _TOO_FEW, _AMBIGUOUS, _INCONSISTENT, _GATED, _PREDICTED = 0, 1, 3, 6, 7, 8
# uwbswarm.tracking.windowed.MISFIT and CONTRADICTED (a test holds them equal).
_MISFIT, _CONTRADICTED = 1, 2
# Velocity variance of a track restarted from a check fix, (m/s)² (the tag may be moving: 2 m/s).
_START_VELOCITY_VAR = 4.0
# Variance kept on the fixed z and vz of a 2-D track (m², m²/s²): tiny, so that every matrix stays invertible.
_FIXED_VAR = 1e-12
_MIN_DIST = 1e-9


@_jit
def _predict(x: Arr, p: Arr, k: int, dt: float, q: float, two_d: bool, h: float) -> Any:
    """x <- F x, P <- F P F^T + Q over dt for tag k (in place); 2-D tracks keep z = h, vz = 0."""
    if dt > 0.0:
        for a in range(3):
            x[k, a] += dt * x[k, a + 3]  # p <- p + dt v
        fp = np.empty((6, 6))
        for r in range(6):
            for c in range(6):
                fp[r, c] = p[k, r, c] + (dt * p[k, r + 3, c] if r < 3 else 0.0)  # F P
        for r in range(6):
            for c in range(6):
                p[k, r, c] = fp[r, c] + (dt * fp[r, c + 3] if c < 3 else 0.0)  # (F P) F^T
        q3, q2, q1 = q * dt**3 / 3.0, q * dt**2 / 2.0, q * dt
        for a in range(3):
            p[k, a, a] += q3  # Q = q [[dt³/3 I, dt²/2 I], [dt²/2 I, dt I]]
            p[k, a, a + 3] += q2
            p[k, a + 3, a] += q2
            p[k, a + 3, a + 3] += q1
    if two_d:
        x[k, 2] = h
        x[k, 5] = 0.0
        for c in range(6):
            p[k, 2, c] = 0.0
            p[k, c, 2] = 0.0
            p[k, 5, c] = 0.0
            p[k, c, 5] = 0.0
        p[k, 2, 2] = _FIXED_VAR
        p[k, 5, 5] = _FIXED_VAR


@_jit
def _gain(p: Arr, k: int, u: Arr) -> Any:
    """P Hᵀ (6,) for H = [uᵀ, 0]."""
    pht = np.zeros(6)
    for r in range(6):
        for c in range(3):
            pht[r] += p[k, r, c] * u[c]
    return pht


@_jit
def _apply(x: Arr, p: Arr, k: int, pht: Arr, s: float, nu: float) -> Any:
    """x <- x + K nu, P <- P - K (P Hᵀ)ᵀ with K = P Hᵀ / S (in place)."""
    for r in range(6):
        x[k, r] += pht[r] / s * nu
    for r in range(6):
        for c in range(6):
            p[k, r, c] -= pht[r] * pht[c] / s
    for r in range(6):
        for c in range(r + 1, 6):
            m = 0.5 * (p[k, r, c] + p[k, c, r])
            p[k, r, c] = m
            p[k, c, r] = m


@_jit
def _innovation(x: Arr, k: int, point: Arr, z: float, two_d: bool) -> Any:
    """(u, nu): unit vector from ``point`` to tag k (zero z in 2-D) and the innovation z - |p - point|."""
    u = np.empty(3)
    dist = 0.0
    for a in range(3):
        u[a] = x[k, a] - point[a]
        dist += u[a] * u[a]
    dist = max(np.sqrt(dist), _MIN_DIST)
    for a in range(3):
        u[a] /= dist
    if two_d:
        u[2] = 0.0  # z is known: the range does not move it
    return u, z - dist


@_jit
def _robust_s(s: float, nu: float, r: float, huber_c: float) -> Any:
    """Innovation variance with the Huber inflation R -> R / w, w = c sqrt(S) / |nu| beyond c sigmas."""
    a = abs(nu) / np.sqrt(s)
    if huber_c > 0.0 and a > huber_c:
        return s + r * (a / huber_c - 1.0)
    return s


@_jit
def _chol_solve_into(a: Arr, b: Arr, chol: Arr, x: Arr) -> None:
    """x = a^-1 b for a small symmetric positive-definite a (d, d) and b (d, c), by Cholesky (``chol`` is
    work space of a's shape).

    Written out because these matrices are at most 6 x 6: loops compile in a fraction of the time of
    numba's LAPACK bindings (the first use after an install waits for the compiler) and run as fast.
    """
    d = a.shape[0]
    for i in range(d):
        for j in range(i + 1):
            s = a[i, j]
            for q in range(j):
                s -= chol[i, q] * chol[j, q]
            if i == j:
                chol[i, i] = np.sqrt(max(s, 1e-300))
            else:
                chol[i, j] = s / chol[j, j]
    for c in range(b.shape[1]):
        for i in range(d):  # L y = b
            s = b[i, c]
            for q in range(i):
                s -= chol[i, q] * x[q, c]
            x[i, c] = s / chol[i, i]
        for i in range(d - 1, -1, -1):  # Lᵀ x = y
            s = x[i, c]
            for q in range(i + 1, d):
                s -= chol[q, i] * x[q, c]
            x[i, c] = s / chol[i, i]


@_jit
def _chol_solve(a: Arr, b: Arr) -> Arr:
    """x = a^-1 b (see :func:`_chol_solve_into`)."""
    x = np.empty_like(b)
    _chol_solve_into(a, b, np.zeros_like(a), x)
    return x


@_jit
def _mahalanobis(x: Arr, p: Arr, k: int, fix: Arr, fix_p: Arr, two_d: bool) -> float:
    """d² = (x - fix)ᵀ (P + P_fix)^-1 (x - fix) over the position (x, y only in 2-D)."""
    d = 2 if two_d else 3
    s = np.empty((d, d))
    e = np.empty((d, 1))
    for r in range(d):
        e[r, 0] = x[k, r] - fix[r]
        for c in range(d):
            s[r, c] = p[k, r, c] + fix_p[r, c]
    y = _chol_solve(s, e)
    total = 0.0
    for r in range(d):
        total += e[r, 0] * y[r, 0]
    return total


@_jit
def _keep_side(x: Arr, p: Arr, k: int, plane: Arr) -> None:
    """Reflect tag k's state across the anchors' plane when it crossed to the side the prior excludes.

    ``plane`` is ``(c_x, c_y, c_z, n_x, n_y, n_z, sign)``: a point, the unit normal, and the side (+1 the
    normal's side, -1 the other, 0 no prior). With coplanar anchors the ranges cannot tell a state from its
    mirror image, so a track that drifts through the plane (near it the range Jacobian loses its normal
    component) would continue on the wrong side; the reflection ``R = I - 2 n nᵀ`` maps it to its mirror,
    position and velocity, with ``P <- R P Rᵀ``.
    """
    sign = plane[6]
    if sign == 0.0:
        return
    off = 0.0
    for a in range(3):
        off += (x[k, a] - plane[a]) * plane[3 + a]
    if off * sign >= 0.0:
        return
    vn = 0.0
    for a in range(3):
        vn += x[k, 3 + a] * plane[3 + a]
    for a in range(3):
        x[k, a] -= 2.0 * off * plane[3 + a]
        x[k, 3 + a] -= 2.0 * vn * plane[3 + a]
    refl = np.eye(6)
    for r in range(3):
        for c in range(3):
            refl[r, c] -= 2.0 * plane[3 + r] * plane[3 + c]
            refl[3 + r, 3 + c] -= 2.0 * plane[3 + r] * plane[3 + c]
    tmp = np.zeros((6, 6))
    for r in range(6):
        for c in range(6):
            v = 0.0
            for q in range(6):
                v += refl[r, q] * p[k, q, c]
            tmp[r, c] = v
    for r in range(6):
        for c in range(6):
            v = 0.0
            for q in range(6):
                v += tmp[r, q] * refl[c, q]
            p[k, r, c] = v


@_jit
def _copy_state(dx: Arr, dp: Arr, i: int, sx: Arr, sp: Arr, j: int) -> None:
    """dx[i], dp[i] = sx[j], sp[j] for states (6,) and covariances (6, 6), as loops (slice assignments
    cost numba seconds of compilation each)."""
    for r in range(6):
        dx[i, r] = sx[j, r]
        for c in range(6):
            dp[i, r, c] = sp[j, r, c]


@_jit
def _record(
    n_nodes: Arr,
    k: int,
    t: float,
    x: Arr,
    p: Arr,
    last_node: Arr,
    rec_tag: Arr,
    rec_prev: Arr,
    rec_t: Arr,
    rec_x: Arr,
    rec_p: Arr,
    start: bool,
) -> Any:
    n = n_nodes[0]
    rec_tag[n] = k
    rec_prev[n] = -1 if start else last_node[k]
    rec_t[n] = t
    _copy_state(rec_x, rec_p, n, x, p, k)
    last_node[k] = n
    n_nodes[0] = n + 1
    return n


@_jit
def run_events(
    i0: int,
    ev_t: Arr,
    ev_kind: Arr,
    ev_tag: Arr,
    ev_other: Arr,
    ev_z: Arr,
    ev_sig: Arr,
    ev_h: Arr,
    anchors: Arr,
    x: Arr,
    p: Arr,
    t_state: Arr,
    t_acc: Arr,
    live: Arr,
    n_rej: Arr,
    amb: Arr,
    pend: Arr,
    pend_x: Arr,
    pend_p: Arr,
    pend_prior: Arr,
    retry: Arr,
    plane: Arr,
    cnt_used: Arr,
    cnt_gated: Arr,
    q: Arr,
    gate: float,
    huber_c: float,
    max_gap: float,
    max_rej: int,
    two_d: bool,
    record: bool,
    n_nodes: Arr,
    last_node: Arr,
    rec_tag: Arr,
    rec_prev: Arr,
    rec_t: Arr,
    rec_x: Arr,
    rec_p: Arr,
    ev_nis: Arr,
    ev_s: Arr,
    ev_acc: Arr,
    out_node: Arr,
    out_x: Arr,
    out_p: Arr,
    out_used: Arr,
    out_status: Arr,
    chk_x: Arr,
    chk_p: Arr,
    chk_ok: Arr,
    chk_bad: Arr,
    chk_gate: float,
    chk_n: int,
    n_bad: Arr,
    starts: Arr,
) -> int:
    """Process events from ``i0``; return the index of the first event that needs a start, or E at the end."""
    e_total = ev_t.shape[0]
    for i in range(i0, e_total):
        t = ev_t[i]
        k = ev_tag[i]
        kind = ev_kind[i]
        h = ev_h[i]
        if live[k] and t - t_acc[k] > max_gap:
            live[k] = False  # a long gap: the track is dropped and restarted from a new fix
            pend[k] = -1
        if not live[k]:
            if pend[k] == i:
                live[k] = True
                _copy_state(x, p, k, pend_x, pend_p, k)
                t_state[k] = t
                t_acc[k] = t
                n_rej[k] = 0
                _predict(x, p, k, 0.0, q[k], two_d, x[k, 2] if np.isnan(h) else h)
                if record:
                    _record(n_nodes, k, t, x, p, last_node, rec_tag, rec_prev, rec_t, rec_x, rec_p, True)
                if kind != EV_OUTPUT and not pend_prior[k]:
                    continue  # the start fix already holds this range (a prior, x0, does not)
            elif (pend[k] < i or retry[k] == i) and kind != EV_OUTPUT:
                return i  # the caller looks for a start (again, at a retry event)
            else:
                if kind == EV_OUTPUT:
                    n = ev_other[i]
                    out_status[n] = _INCONSISTENT if chk_bad[n] == _CONTRADICTED else _TOO_FEW
                    out_node[n] = -1
                    cnt_used[k] = 0
                    cnt_gated[k] = 0
                continue
        if kind == EV_INTER:
            j = ev_other[i]
            if not live[j] or (live[j] and t - t_acc[j] > max_gap):
                continue  # the other tag has no track: nothing to range against
        _predict(x, p, k, t - t_state[k], q[k], two_d, x[k, 2] if np.isnan(h) else h)
        t_state[k] = t
        if kind == EV_OUTPUT:
            n = ev_other[i]
            # Integrity check against the independent windowed fix of this output time: a track that
            # disagrees beyond the gate is INCONSISTENT; chk_n disagreements in a row restart it there
            # (a filter that slid into a false minimum of the range cost never leaves it by itself). Where
            # the ranges disagree with the anchors (chk_bad: windowed.CONTRADICTED; or MISFIT while the
            # track gates ranges) the row is INCONSISTENT too: a track that holds out the ranges it cannot
            # fit would otherwise say OK, metres off. A MISFIT alone is no proof: a window's ranges are up to
            # max_age apart, and a fast tag's fix fails its test from the motion.
            disagree = False
            if chk_ok[n]:
                m2 = _mahalanobis(x, p, k, chk_x[n], chk_p[n], two_d)
                disagree = m2 > chk_gate
                n_bad[k] = n_bad[k] + 1 if disagree else 0
                if n_bad[k] >= chk_n:
                    for a in range(6):
                        x[k, a] = chk_x[n, a] if a < 3 else 0.0
                        for c in range(6):
                            p[k, a, c] = chk_p[n, a, c] if (a < 3 and c < 3) else 0.0
                    for a in range(3, 6):
                        p[k, a, a] = _START_VELOCITY_VAR
                    _predict(x, p, k, 0.0, q[k], two_d, x[k, 2])
                    t_acc[k] = t
                    n_rej[k] = 0
                    n_bad[k] = 0
                    amb[k] = False
                    starts[k] += 1
                    disagree = False
                    last_node[k] = -1  # the smoother passes nothing back across a restart
            _copy_state(out_x, out_p, n, x, p, k)
            out_used[n] = cnt_used[k]
            misfit = chk_bad[n] == _CONTRADICTED or (chk_bad[n] == _MISFIT and cnt_gated[k] > 0)
            if disagree or misfit:
                out_status[n] = _INCONSISTENT
            elif cnt_used[k] > 0:
                out_status[n] = _AMBIGUOUS if amb[k] else _OK
            elif cnt_gated[k] > 0:
                out_status[n] = _GATED
            else:
                out_status[n] = _PREDICTED
            cnt_used[k] = 0
            cnt_gated[k] = 0
            out_node[n] = -1
            if record:
                out_node[n] = _record(
                    n_nodes, k, t, x, p, last_node, rec_tag, rec_prev, rec_t, rec_x, rec_p, False
                )
            continue
        r = ev_sig[i] * ev_sig[i]
        if kind == EV_ANCHOR:
            u, nu = _innovation(x, k, anchors[ev_other[i]], ev_z[i], two_d)
            pht = _gain(p, k, u)
            s = r
            for a in range(3):
                s += u[a] * pht[a]  # S = H P Hᵀ + R
            ev_nis[i] = nu * nu / s
            ev_s[i] = s
            if nu * nu <= gate * s:  # NIS inside the chi-square gate
                _apply(x, p, k, pht, _robust_s(s, nu, r, huber_c), nu)
                _keep_side(x, p, k, plane)
                ev_acc[i] = True
                cnt_used[k] += 1
                t_acc[k] = t
                n_rej[k] = 0
            else:
                cnt_gated[k] += 1
                n_rej[k] += 1
            if record:
                _record(n_nodes, k, t, x, p, last_node, rec_tag, rec_prev, rec_t, rec_x, rec_p, False)
        else:
            # Each side is updated against the other's prior, whose position variance along u adds to R
            # (the cross-covariance of the two tracks is not kept).
            j = ev_other[i]
            _predict(x, p, j, t - t_state[j], q[j], two_d, x[j, 2])
            t_state[j] = t
            pj = np.empty(3)
            pk = np.empty(3)
            for a in range(3):
                pj[a] = x[j, a]
                pk[a] = x[k, a]
            uk, nuk = _innovation(x, k, pj, ev_z[i], two_d)
            uj, nuj = _innovation(x, j, pk, ev_z[i], two_d)
            phk = _gain(p, k, uk)
            phj = _gain(p, j, uj)
            sk, sj = r, r
            for a in range(3):
                sk += uk[a] * phk[a] + uj[a] * phj[a]  # H_k P_k H_kᵀ + R + uᵀ P_j u
            sj = sk
            ev_nis[i] = nuk * nuk / sk
            ev_s[i] = sk
            if nuk * nuk <= gate * sk:
                _apply(x, p, k, phk, _robust_s(sk, nuk, r, huber_c), nuk)
                _apply(x, p, j, phj, _robust_s(sj, nuj, r, huber_c), nuj)
                _keep_side(x, p, k, plane)
                _keep_side(x, p, j, plane)
                ev_acc[i] = True
                cnt_used[k] += 1
                cnt_used[j] += 1
                t_acc[k] = t
                t_acc[j] = t
            else:
                cnt_gated[k] += 1
                cnt_gated[j] += 1
            if record:
                _record(n_nodes, k, t, x, p, last_node, rec_tag, rec_prev, rec_t, rec_x, rec_p, False)
                _record(n_nodes, j, t, x, p, last_node, rec_tag, rec_prev, rec_t, rec_x, rec_p, False)
        if n_rej[k] >= max_rej:
            live[k] = False  # every recent range gated out: the track has diverged; restart it
            pend[k] = -1
    return int(e_total)


@_jit
def rts_nodes(
    n_nodes: int, rec_tag: Arr, rec_prev: Arr, rec_t: Arr, rec_x: Arr, rec_p: Arr, q: Arr, two_d: bool
) -> Any:
    """Rauch-Tung-Striebel over every tag's chain of nodes; returns smoothed (x, P) per node.

    For a node n with predecessor m (dt = t_n - t_m)::

        x_pred = F x_m,  P_pred = F P_m Fᵀ + Q
        C      = P_m Fᵀ P_pred^-1                 smoother gain
        x_m|N  = x_m + C (x_n|N - x_pred)
        P_m|N  = P_m + C (P_n|N - P_pred) Cᵀ

    Nodes are visited last first, so ``x_n|N`` is final when its predecessor uses it. 2-D tracks smooth
    the x, y, vx, vy block only (z and vz are fixed).
    """
    xs = rec_x[:n_nodes].copy()
    ps = rec_p[:n_nodes].copy()
    if two_d:
        idx = np.array([0, 1, 3, 4])
    else:
        idx = np.arange(6)
    d = idx.shape[0]
    # Work arrays allocated once: a node costs a few microseconds, and an allocation is a good part of that.
    fpm = np.empty((6, 6))  # F P_m
    pp = np.empty((6, 6))  # P_pred
    xp = np.empty(6)  # x_pred
    pp_s = np.empty((d, d))
    fpm_s = np.empty((d, d))
    chol = np.empty((d, d))
    c_t = np.empty((d, d))  # Cᵀ
    dx = np.empty(d)
    dp = np.empty((d, d))
    cdp = np.empty((d, d))
    for n in range(n_nodes - 1, -1, -1):
        m = rec_prev[n]
        if m < 0:
            continue
        dt = rec_t[n] - rec_t[m]
        for r in range(6):  # F P_m = P_m with dt times the velocity rows added to the position rows
            xp[r] = rec_x[m, r] + (dt * rec_x[m, r + 3] if r < 3 else 0.0)
            for c in range(6):
                fpm[r, c] = rec_p[m, r, c] + (dt * rec_p[m, r + 3, c] if r < 3 else 0.0)
        for r in range(6):  # P_pred = (F P_m) Fᵀ + Q
            for c in range(6):
                pp[r, c] = fpm[r, c] + (dt * fpm[r, c + 3] if c < 3 else 0.0)
        qn = q[rec_tag[n]]  # the node's tag's process noise
        q3, q2, q1 = qn * dt**3 / 3.0, qn * dt**2 / 2.0, qn * dt
        for a in range(3):
            pp[a, a] += q3
            pp[a, a + 3] += q2
            pp[a + 3, a] += q2
            pp[a + 3, a + 3] += q1
        for r in range(d):
            for c in range(d):
                pp_s[r, c] = pp[idx[r], idx[c]]
                fpm_s[r, c] = fpm[idx[r], idx[c]]
        # C = P_m Fᵀ P_pred^-1, computed as Cᵀ = P_pred^-1 (F P_m) (both symmetric), by Cholesky.
        _chol_solve_into(pp_s, fpm_s, chol, c_t)
        for r in range(d):
            dx[r] = xs[n, idx[r]] - xp[idx[r]]
            for c in range(d):
                dp[r, c] = ps[n, idx[r], idx[c]] - pp_s[r, c]
        for r in range(d):  # x_m|N = x_m + C dx
            v = 0.0
            for k in range(d):
                v += c_t[k, r] * dx[k]
            xs[m, idx[r]] = rec_x[m, idx[r]] + v
        for r in range(d):  # C dP
            for c in range(d):
                v = 0.0
                for k in range(d):
                    v += c_t[k, r] * dp[k, c]
                cdp[r, c] = v
        for r in range(d):  # P_m|N = P_m + C dP Cᵀ
            for c in range(d):
                v = 0.0
                for k in range(d):
                    v += cdp[r, k] * c_t[k, c]
                ps[m, idx[r], idx[c]] = rec_p[m, idx[r], idx[c]] + v
        for r in range(6):
            for c in range(r + 1, 6):
                v = 0.5 * (ps[m, r, c] + ps[m, c, r])
                ps[m, r, c] = v
                ps[m, c, r] = v
    return xs, ps
