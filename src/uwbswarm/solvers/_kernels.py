"""Compiled per-fix loops behind the batched solvers (numba, parallel over fixes).

Written by hand because no library solves millions of independent 3-unknown least-squares problems well:
NumPy needs one pass over (B, M) temporaries per arithmetic step (a Levenberg-Marquardt iteration is ~30
passes), and SciPy / GTSAM solve one problem per Python call. Each loop here keeps one fix in registers and
walks its M ranges once per step, so the cost is the memory traffic of the inputs and outputs.

Conventions (internal to :mod:`uwbswarm.solvers`):

* ``at`` (3, M): the problem's centred anchor coordinates the unknowns see, one row per axis (so the loops
  over anchors run on contiguous memory and vectorise), with a zero z row in 2-D (known-height) mode, where
  ``offset`` (M,) carries ``(h - a_z)^2``; ``dims`` is 3 or 2.
* In 2-D mode the unknown z stays 0: the z row and column of every normal matrix are set to the identity,
  which leaves the x, y block (and so the 2-D solution) unchanged.
* ``w`` (B, M) weights, 0 for an unused range (whose range, maybe NaN, is then never used).
* Inner loops over anchors are branch-free (selects instead of ``continue``) and may reassociate sums
  (``fastmath`` reassoc/contract only: NaN and inf keep their IEEE meaning).

The NumPy versions in ``result.py`` / ``gauss_newton.py`` compute the same quantities and are kept for the
cases these loops do not cover (IRLS weight functions); tests/solvers/test_kernels.py compares the two. One
exception: plain Levenberg-Marquardt over anchors all at one height runs in (x, y, h²) here
(:func:`_lm_row`), while the NumPy loop holds z in their plane and steps off it where it is a saddle.

numba's disk cache is keyed on each defining file alone: :mod:`uwbswarm.solvers._exclusion` calls the row
loops here, so its ``KERNELS_DIGEST`` must follow this file (a test says when), or a cached round keeps
calling an old loop.
"""

from __future__ import annotations

import functools
import logging
import math
import os
import threading
import types
from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba
import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import Arr, FloatArray

__all__ = [
    "CAUCHY",
    "GIVEN",
    "HUBER",
    "INFORMATION",
    "LINEAR",
    "MIN_DIST",
    "TUKEY",
    "as3",
    "finish_kernel",
    "finite_rows",
    "irls_kernel",
    "leverage_kernel",
    "linear_map_kernel",
    "lm_kernel",
    "lookup_kernel",
    "masked_copy_kernel",
    "model_distances_kernel",
    "outer_products",
    "pattern_codes_kernel",
    "row_counts",
    "valid_ranges_kernel",
]

_F = TypeVar("_F", bound=Callable[..., Any])


#: numba's threading layer for the parallel loops (batches from :data:`SERIAL_BELOW` fixes), chosen by
#: measurement: ``benchmarks/bench_solvers_speed.py --section 3`` times lls, gn and auto at 1e5 and 1e6 fixes
#: and auto NLOS at 1e5 under each layer in its own process, with one of the 2 cores kept busy and as the
#: machine is (other work on it, load 2.4-3.3). In two such runs of 3 (7 rows each), with the busy core,
#: ``workqueue`` had the best time in all 14 rows against ``omp`` (1.0-2.6x) and the better median in 12;
#: as the machine was, the better median in 12 of 14 (``omp`` was up to 1.8x faster when both cores happened
#: to be free, and up to 3.5x slower when not: its threads wait at each loop's barrier for a busy core).
#: ``tbb`` (the ``tbb`` wheel, which numba finds only with LD_LIBRARY_PATH set to the venv's lib) was
#: ahead of ``workqueue`` in about half the rows and behind in the rest: no clear win, so no new dependency.
#: The layer is set at the first parallel launch; a user's NUMBA_THREADING_LAYER is left alone.
PARALLEL_LAYER = "workqueue"

#: Held around parallel launches while the layer running them may be numba's workqueue, which aborts the
#: process when two threads (a Dask threaded sweep, a server) launch parallel loops at once; after the first
#: launch it is used only if that layer is the one numba started.
_LAUNCH_LOCK = threading.Lock()
_layer_threadsafe: list[bool] = []  # known after the first parallel launch


def _choose_layer() -> None:
    """Before the first parallel loop of the process: numba's layer is :data:`PARALLEL_LAYER` unless the
    user set NUMBA_THREADING_LAYER, or another library's parallel code has already started one."""
    from numba.np.ufunc import parallel

    if "NUMBA_THREADING_LAYER" not in os.environ and not getattr(parallel, "_is_initialized", False):
        numba.config.THREADING_LAYER = PARALLEL_LAYER  # type: ignore[attr-defined]


def _launch_parallel(build: Any, args: tuple[Any, ...]) -> Any:
    """Run a parallel build, serialised while the threading layer may be the workqueue."""
    if _layer_threadsafe and _layer_threadsafe[0]:
        return build(*args)
    with _LAUNCH_LOCK:
        out = build(*args)
        if not _layer_threadsafe:
            try:
                _layer_threadsafe.append(numba.threading_layer() != "workqueue")  # type: ignore[attr-defined]
            except ValueError:  # no layer started (not expected after a parallel loop): keep the lock
                pass
        return out


#: Batches (the longest leading axis of a kernel's arrays) below this run the loop's serial build. Measured
#: by section 4 of benchmarks/bench_solvers_speed.py (workqueue layer, 2 cores; serial / parallel time): with
#: one core busy the parallel build gains nothing below 1e5 fixes (0.72-1.08 for gn and auto from 3,000 to
#: 30,000 fixes, 1.03-1.05 at 1e5); on an idle machine it wins from 10,000-30,000 fixes (1.0-1.9 at 30,000).
#: A robot's computer is rarely idle, so threads start at 1e5. The parallel build compiles only when a batch
#: this large first comes (the serial one compiles in about half the time, which is most of a first run's
#: wait after an install).
SERIAL_BELOW = 100_000


_log = logging.getLogger(__name__)
_announced = threading.Event()


def _announce_compile(dispatcher: Any) -> None:
    """Log once per process, before the first loop that numba's on-disk cache does not hold compiles (a
    first run after an install or an upgrade waits several seconds for it)."""
    if _announced.is_set() or dispatcher.signatures:
        return
    try:
        cached = bool(dispatcher._cache._cache_file._load_index())  # numba internals: guarded
    except Exception:
        return
    if not cached:
        _announced.set()
        _log.warning("compiling the solver loops (first use only; later runs load them from the cache)")


def _kernel(parallel: bool = False, small: Callable[..., Any] | None = None) -> Callable[[_F], _F]:
    """numba.njit with the options every loop here uses (compiled on first use, cached on disk).

    A parallel loop gets two builds: a serial one (``prange`` runs as ``range``) for batches below
    :data:`SERIAL_BELOW`, and the parallel one, compiled when a large batch first needs it, run on the
    layer :data:`PARALLEL_LAYER` and under :data:`_LAUNCH_LOCK` where the layer needs it. ``small``: a NumPy
    function with the same arguments and exactly the same results (integer and boolean work) that replaces
    the serial build below :data:`SERIAL_BELOW`, where it is as fast and spares a first run compiling one
    more loop. The serial build stays reachable as the wrapper's ``serial`` attribute (the tests compare
    the two).
    """

    def jit(parallel: bool) -> Any:
        return numba.njit(
            parallel=parallel, nogil=True, cache=True, error_model="numpy", fastmath={"reassoc", "contract"}
        )

    if not parallel:
        return cast(Callable[[_F], _F], jit(False))

    def decorate(fn: _F) -> _F:
        # The serial build from a copy of the function under its own name, so that the two builds keep
        # separate entries in numba's on-disk cache (it indexes by the function's qualified name).
        twin = types.FunctionType(fn.__code__, fn.__globals__, fn.__name__, fn.__defaults__, fn.__closure__)
        twin.__qualname__ = f"{fn.__qualname__}__serial"
        serial = jit(False)(twin)
        built: list[Any] = []
        used: set[str] = set()

        @functools.wraps(fn)
        def launch(*args: Any) -> Any:
            # The batch: the longest leading axis of the array arguments (their loops run over it).
            rows = 0
            for a in args:
                if isinstance(a, np.ndarray) and a.ndim and a.shape[0] > rows:
                    rows = a.shape[0]
            if rows < SERIAL_BELOW:
                if small is not None:
                    return small(*args)
                if not used:  # (a dispatcher's signatures list costs ~0.1 ms: checked once)
                    used.add("serial")
                    _announce_compile(serial)
                return serial(*args)
            if not built:
                _choose_layer()
                built.append(jit(True)(fn))
                _announce_compile(built[0])
            return _launch_parallel(built[0], args)

        launch.serial = serial  # type: ignore[attr-defined]
        return cast(_F, launch)

    return decorate


#: Distances below this (m) are floored when dividing by them (a tag sitting exactly on an anchor).
MIN_DIST = 1e-9


@_kernel()
def _inv3(c00: float, c01: float, c02: float, c11: float, c12: float, c22: float) -> tuple[float, ...]:
    """Cofactor inverse of a symmetric 3x3 matrix: (i00, i01, i02, i11, i12, i22); NaN if singular."""
    k00 = c11 * c22 - c12 * c12
    k01 = c02 * c12 - c01 * c22
    k02 = c01 * c12 - c02 * c11
    det = c00 * k00 + c01 * k01 + c02 * k02
    if det == 0.0:
        nan = math.nan
        return nan, nan, nan, nan, nan, nan
    s = 1.0 / det
    return (
        k00 * s,
        k01 * s,
        k02 * s,
        (c00 * c22 - c02 * c02) * s,
        (c01 * c02 - c00 * c12) * s,
        (c00 * c11 - c01 * c01) * s,
    )


@_kernel()
def _lm_step(
    c00: float,
    c01: float,
    c02: float,
    c11: float,
    c12: float,
    c22: float,
    g0: float,
    g1: float,
    g2: float,
    lam: float,
    dims: int,
) -> tuple[float, float, float, bool]:
    """The damped Gauss-Newton step ``(C + lam diag C)^-1 g`` (z held in 2-D); a NaN component is 0; and
    whether C was singular in 3-D. Then z is held too and the step is in x, y (a point in coplanar anchors'
    plane, where no range sees its normal: :func:`_across_plane` says whether to leave it)."""
    f = 1.0 + lam
    held = False
    if dims == 2:
        i00, i01, i02, i11, i12, i22 = _inv3(c00 * f, c01, 0.0, c11 * f, 0.0, 1.0)
    else:
        i00, i01, i02, i11, i12, i22 = _inv3(c00 * f, c01, c02, c11 * f, c12, c22 * f)
        if math.isnan(i00):
            held = True
            i00, i01, i02, i11, i12, i22 = _inv3(c00 * f, c01, 0.0, c11 * f, 0.0, 1.0)
            i02 = i12 = i22 = 0.0
    s0 = i00 * g0 + i01 * g1 + i02 * g2
    s1 = i01 * g0 + i11 * g1 + i12 * g2
    s2 = i02 * g0 + i12 * g1 + i22 * g2 if dims == 3 else 0.0
    return (
        0.0 if math.isnan(s0) else s0,
        0.0 if math.isnan(s1) else s1,
        0.0 if math.isnan(s2) else s2,
        held,
    )


@_kernel()
def _across_plane(at: Arr, offset: Arr, d: Arr, w: Arr, b: int, x0: float, x1: float, x2: float) -> float:
    """The move off coplanar anchors' plane (along +z) from a point in it, m: 0 where the plane is the
    cost's minimum across it.

    In the plane no range sees the height h, so Gauss-Newton has no step for it. To fourth order, with the
    residuals e_i and distances rho_i in the plane, the cost is ``sum w (e - h² / (2 rho))²`` = ``cost -
    h² sum(w e / rho) + h⁴ / 4 sum(w / rho²)``: where the ranges are longer than the plane allows
    (``sum w e / rho > 0``) the plane is a saddle and the minimum lies at ``h² = 2 sum(w e / rho) / sum(w /
    rho²)``; elsewhere it is the minimum. Without this step a fix started in the plane stayed in it.
    """
    a = 0.0
    q = 0.0
    for i in range(at.shape[1]):
        wi = w[b, i]
        if wi == 0.0:
            continue
        e0, e1, e2 = x0 - at[0, i], x1 - at[1, i], x2 - at[2, i]
        dist = max(math.sqrt(max(e0 * e0 + e1 * e1 + e2 * e2 + offset[i], 0.0)), MIN_DIST)
        a += wi * (d[b, i] - dist) / dist
        q += wi / (dist * dist)
    if not (a > 0.0 and q > 0.0):  # NaN too
        return 0.0
    return math.sqrt(2.0 * a / q)


@_kernel()
def _cond(c00: float, c01: float, c02: float, c11: float, c12: float, c22: float, dims: int) -> float:
    """2-norm condition number of a symmetric PSD matrix (the x, y block when dims is 2).

    Same closed forms and zero threshold as :func:`uwbswarm.geometry.cond_sym`.
    """
    if dims == 2:
        m = 0.5 * (c00 + c11)
        h = math.hypot(0.5 * (c00 - c11), c01)
        lo, hi = abs(m - h), abs(m + h)
        if lo > hi:
            lo, hi = hi, lo
    else:
        q = (c00 + c11 + c22) / 3.0
        b00, b11, b22 = c00 - q, c11 - q, c22 - q
        p1 = c01 * c01 + c02 * c02 + c12 * c12
        p = math.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1) / 6.0)
        detb = b00 * (b11 * b22 - c12 * c12) - c01 * (c01 * b22 - c12 * c02) + c02 * (c01 * c12 - b11 * c02)
        r = detb / (2.0 * p * p * p) if p > 0.0 else 0.0
        r = min(max(r, -1.0), 1.0)
        phi = math.acos(r) / 3.0
        e_hi = q + 2.0 * p * math.cos(phi)
        e_lo = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
        e_mid = 3.0 * q - e_hi - e_lo
        lo = min(abs(e_lo), abs(e_mid), abs(e_hi))
        hi = max(abs(e_lo), abs(e_mid), abs(e_hi))
    if math.isnan(hi) or math.isnan(lo):
        return math.nan
    if lo > hi * 1e-13:
        return hi / lo
    return math.inf


@_kernel()
def _normal(
    at: Arr, offset: Arr, d: Arr, w: Arr, b: int, x0: float, x1: float, x2: float
) -> tuple[float, ...]:
    """Normal matrix ``sum w u u^T``, ``sum w r u`` (= -J^T W r) and the cost ``sum w r^2`` at x."""
    c00 = c01 = c02 = c11 = c12 = c22 = 0.0
    g0 = g1 = g2 = 0.0
    cost = 0.0
    for i in range(at.shape[1]):
        wi = w[b, i]
        e0, e1, e2 = x0 - at[0, i], x1 - at[1, i], x2 - at[2, i]
        dist = math.sqrt(max(e0 * e0 + e1 * e1 + e2 * e2 + offset[i], 0.0))
        r = d[b, i] - dist if wi != 0.0 else 0.0
        cost += wi * r * r
        inv = 1.0 / max(dist, MIN_DIST)
        q = wi * inv * inv
        c00 += q * e0 * e0
        c01 += q * e0 * e1
        c02 += q * e0 * e2
        c11 += q * e1 * e1
        c12 += q * e1 * e2
        c22 += q * e2 * e2
        t = wi * r * inv
        g0 += t * e0
        g1 += t * e1
        g2 += t * e2
    return c00, c01, c02, c11, c12, c22, g0, g1, g2, cost


@_kernel()
def _one_level(at: Arr, w: Arr, b: int) -> float:
    """The height every anchor that fix b uses shares, or NaN when they are not all at one height."""
    level = math.nan
    for i in range(at.shape[1]):
        if w[b, i] == 0.0:
            continue
        if math.isnan(level):
            level = at[2, i]
        elif at[2, i] != level:
            return math.nan
    return level


@_kernel()
def _flat_normal(at: Arr, d: Arr, w: Arr, b: int, x0: float, x1: float, s: float) -> tuple[float, ...]:
    """:func:`_normal` in the unknowns (x, y, s = h²) of anchors all at one height (h above it: the flat
    fixes of :func:`_lm_row`)."""
    c00 = c01 = c02 = c11 = c12 = c22 = 0.0
    g0 = g1 = g2 = 0.0
    cost = 0.0
    for i in range(at.shape[1]):
        wi = w[b, i]
        if wi == 0.0:
            continue
        e0, e1 = x0 - at[0, i], x1 - at[1, i]
        dist = max(math.sqrt(e0 * e0 + e1 * e1 + s), MIN_DIST)
        r = d[b, i] - dist
        cost += wi * r * r
        j0, j1, j2 = e0 / dist, e1 / dist, 0.5 / dist  # d dist / d (x, y, s)
        c00 += wi * j0 * j0
        c01 += wi * j0 * j1
        c02 += wi * j0 * j2
        c11 += wi * j1 * j1
        c12 += wi * j1 * j2
        c22 += wi * j2 * j2
        g0 += wi * r * j0
        g1 += wi * r * j1
        g2 += wi * r * j2
    return c00, c01, c02, c11, c12, c22, g0, g1, g2, cost


@_kernel()
def _normal_at(
    at: Arr, offset: Arr, d: Arr, w: Arr, b: int, x0: float, x1: float, x2: float, level: float
) -> tuple[float, ...]:
    """:func:`_normal` at (x0, x1, x2), or with ``level`` not NaN :func:`_flat_normal` at (x0, x1, s = x2)."""
    if math.isnan(level):
        return _normal(at, offset, d, w, b, x0, x1, x2)
    return _flat_normal(at, d, w, b, x0, x1, x2)


@_kernel()
def _lm_row(
    at: Arr,
    offset: Arr,
    dims: int,
    d: Arr,
    w: Arr,
    b: int,
    x0: float,
    x1: float,
    x2: float,
    max_iter: int,
    tol: float,
    lam_start: float,
    lam_max: float,
) -> tuple[float, float, float, int, bool, float]:
    """Levenberg-Marquardt on fix b of (d, w) from (x0, x1, x2), the schedule of ``gauss_newton.lm_iterate``:
    the final point, iterations, whether it converged and the final cost ``sum w r^2``.

    A trial point's cost and normal equations come from one pass over its ranges (kept if the step is
    accepted, which is the usual case). A step shorter than ``tol`` ends the fix without that pass (the
    fix moves by less than ``tol`` less than in ``lm_iterate``'s NumPy loop, which takes it). A start
    holding NaN is returned as it is (0 iterations, not converged, cost 0).

    A 3-D fix whose ranges all come from anchors at one height (``level``) is solved in x, y and s = h², the
    squared height above them (kept >= 0), on the side of the plane the start is on (+z from a start in it,
    or within rounding of it: the mirror is the pipeline's to resolve); not the NumPy loop's schedule
    there. In x, y, z a point in the plane is singular (no range sees the height there) and near it the cost
    is quartic in the height, where Gauss-Newton crawls: a fix started in the plane stayed at its start (a
    ground robot's responders: residuals 2.6x the least-squares ones for tags in their plane), and one whose
    minimum is in the plane did not converge in 20 steps. In s the distances are smooth at the plane
    (``d dist / d s = 1 / (2 dist)``), so the minimum in the plane (s = 0, where the ranges are not longer
    than it allows) and off it are both found at Gauss-Newton's rate. In 3-D the offsets are 0
    (``result.prepare``), so the flat normals do not read them.
    """
    if math.isnan(x0) or math.isnan(x1) or math.isnan(x2):
        return x0, x1, x2, 0, False, 0.0
    level = _one_level(at, w, b) if dims == 3 else math.nan
    flat = not math.isnan(level)
    side = 1.0
    if flat:
        side = 1.0 if x2 >= level else -1.0
        x2 = (x2 - level) * (x2 - level)  # s, from here on
    iters = 0
    conv = False
    lam = lam_start
    c00, c01, c02, c11, c12, c22, g0, g1, g2, cost = _normal_at(at, offset, d, w, b, x0, x1, x2, level)
    for _ in range(max_iter):
        s0, s1, s2, _ = _lm_step(c00, c01, c02, c11, c12, c22, g0, g1, g2, lam, dims)
        moved = s2
        if flat:
            if x2 + s2 < 0.0:  # the bound s = 0 holds: the step in x, y with s moved there (an active set)
                s0, s1, _, _ = _lm_step(
                    c00, c01, c02, c11, c12, c22, g0 + c02 * x2, g1 + c12 * x2, 0.0, lam, 2
                )
                s2 = -x2
            moved = math.sqrt(x2 + s2) - math.sqrt(x2)  # the height's move
        iters += 1
        if math.sqrt(s0 * s0 + s1 * s1 + moved * moved) < tol:  # converged: the step is not worth a pass
            conv = True
            break
        t0, t1, t2 = x0 + s0, x1 + s1, x2 + s2
        n00, n01, n02, n11, n12, n22, h0, h1, h2, cost_t = _normal_at(at, offset, d, w, b, t0, t1, t2, level)
        if cost_t < cost:  # accept: the normal equations move with the point
            x0, x1, x2, cost = t0, t1, t2, cost_t
            c00, c01, c02, c11, c12, c22, g0, g1, g2 = n00, n01, n02, n11, n12, n22, h0, h1, h2
            lam = max(lam * 0.1, 1e-12)
        else:
            lam = lam * 10.0
        if lam > lam_max:
            break
    if flat:
        x2 = level + side * math.sqrt(x2)
    return x0, x1, x2, iters, conv, cost


@_kernel(parallel=True)
def lm_kernel(
    at: Arr,
    offset: Arr,
    dims: int,
    d: Arr,
    w: Arr,
    x: Arr,
    max_iter: int,
    tol: float,
    lam_start: float,
    lam_max: float,
    iters: Arr,
    conv: Arr,
    cost_out: Arr,
) -> None:
    """:func:`_lm_row` in place on every row of x (B, 3); iters, conv and cost_out (B,) get its other
    results."""
    for b in numba.prange(x.shape[0]):
        x[b, 0], x[b, 1], x[b, 2], iters[b], conv[b], cost_out[b] = _lm_row(
            at, offset, dims, d, w, b, x[b, 0], x[b, 1], x[b, 2], max_iter, tol, lam_start, lam_max
        )


#: ``loss`` codes of :func:`irls_kernel` (the M-estimator weights of ``loss.irls_weights``).
HUBER, CAUCHY, TUKEY = 0, 1, 2


@_kernel()
def _irls_weight(r: float, s: float, loss: int, c: float, asymmetric: bool) -> float:
    """``w(|r / s|) / s^2`` (``loss.irls_weights``); with ``asymmetric`` a residual <= 0 keeps ``1 / s^2``."""
    if asymmetric and not r > 0.0:
        return 1.0 / (s * s)
    u = abs(r / s)
    if loss == CAUCHY:
        f = 1.0 / (1.0 + (u / c) * (u / c))
    elif loss == HUBER:
        f = 1.0 if u <= c else c / max(u, 1e-300)
    else:
        f = (1.0 - (u / c) * (u / c)) ** 2 if u < c else 0.0
    return f / (s * s)


@_kernel()
def _irls_reweight(
    at: Arr,
    offset: Arr,
    d: Arr,
    sigma: Arr,
    b: int,
    x0: float,
    x1: float,
    x2: float,
    loss: int,
    c: float,
    asymmetric: bool,
    w: Arr,
) -> None:
    """w[b] = the IRLS weights at x where w[b] is not 0 (a range that lost its weight, e.g. beyond Tukey's
    c, stays out, as in the NumPy loop); NaN sigma counts as 1."""
    for i in range(at.shape[1]):
        e0, e1, e2 = x0 - at[0, i], x1 - at[1, i], x2 - at[2, i]
        dist = math.sqrt(max(e0 * e0 + e1 * e1 + e2 * e2 + offset[i], 0.0))
        s = sigma[b, i]
        s = 1.0 if math.isnan(s) else s
        w[b, i] = _irls_weight(d[b, i] - dist, s, loss, c, asymmetric) if w[b, i] != 0.0 else 0.0


@_kernel(parallel=True)
def irls_kernel(
    at: Arr,
    offset: Arr,
    dims: int,
    d: Arr,
    sigma: Arr,
    used: Arr,
    x: Arr,
    max_iter: int,
    tol: float,
    lam_start: float,
    lam_max: float,
    loss: int,
    c: float,
    asymmetric: bool,
    w: Arr,
    iters: Arr,
    conv: Arr,
) -> None:
    """IRLS by Levenberg-Marquardt in place on x (B, 3): the schedule of ``gauss_newton.lm_iterate`` with a
    loss's weights (the NumPy loop's ``weight_fn``), recomputed at every accepted point into w (B, M).

    A trial point is judged with the weights of the current point; an accepted point is taken even when its
    step is below ``tol`` (which then ends the fix), as in the NumPy loop. Ranges with ``used`` False (maybe
    NaN) get weight 0 and are never read. Rows of x holding NaN are left alone.
    """
    for b in numba.prange(x.shape[0]):
        x0, x1, x2 = x[b, 0], x[b, 1], x[b, 2]
        iters[b] = 0
        conv[b] = False
        if math.isnan(x0) or math.isnan(x1) or math.isnan(x2):
            continue
        lam = lam_start
        for i in range(at.shape[1]):
            w[b, i] = 1.0 if used[b, i] else 0.0
        _irls_reweight(at, offset, d, sigma, b, x0, x1, x2, loss, c, asymmetric, w)
        c00, c01, c02, c11, c12, c22, g0, g1, g2, cost = _normal(at, offset, d, w, b, x0, x1, x2)
        for _ in range(max_iter):
            s0, s1, s2, held = _lm_step(c00, c01, c02, c11, c12, c22, g0, g1, g2, lam, dims)
            if held:
                s2 = _across_plane(at, offset, d, w, b, x0, x1, x2) / (1.0 + lam)
            iters[b] += 1
            done = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2) < tol
            t0, t1, t2 = x0 + s0, x1 + s1, x2 + s2
            cost_t = _normal(at, offset, d, w, b, t0, t1, t2)[9]
            if cost_t < cost:  # accept, and reweight at the new point
                x0, x1, x2 = t0, t1, t2
                _irls_reweight(at, offset, d, sigma, b, x0, x1, x2, loss, c, asymmetric, w)
                c00, c01, c02, c11, c12, c22, g0, g1, g2, cost = _normal(at, offset, d, w, b, x0, x1, x2)
                lam = max(lam * 0.1, 1e-12)
            else:
                lam = lam * 10.0
            if done or lam > lam_max:
                conv[b] = lam <= lam_max
                break
        x[b, 0], x[b, 1], x[b, 2] = x0, x1, x2


@_kernel(parallel=True)
def model_distances_kernel(at: Arr, offset: Arr, x: Arr, out: Arr) -> None:
    """out (B, M) = distances from x (B, 3) to every anchor (NaN rows give NaN)."""
    for b in numba.prange(x.shape[0]):
        x0, x1, x2 = x[b, 0], x[b, 1], x[b, 2]
        for i in range(at.shape[1]):
            e0, e1, e2 = x0 - at[0, i], x1 - at[1, i], x2 - at[2, i]
            out[b, i] = math.sqrt(max(e0 * e0 + e1 * e1 + e2 * e2 + offset[i], 0.0))


#: ``mode`` of :func:`finish_kernel`: covariance given by the caller, ``(J^T W J)^-1`` at x, or x and its
#: covariance from the per-pattern linear map (one pass for the linear methods).
GIVEN, INFORMATION, LINEAR = 0, 1, 2


#: Order of the covariance entries in the outer products ``lo`` of the linear maps.
UPPER = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def outer_products(lw: FloatArray) -> FloatArray:
    """(P, 6, M) products ``lw[p, k, i] lw[p, j, i]`` for the (k, j) of :data:`UPPER` (0 beyond dims)."""
    p, dims, m = lw.shape
    out = np.zeros((p, len(UPPER), m))
    for n, (k, j) in enumerate(UPPER):
        if k < dims and j < dims:
            out[:, n] = lw[:, k] * lw[:, j]
    return out


@_kernel()
def _linear_row(
    d: Arr, sigma: Arr, offset: Arr, lw: Arr, qw: Arr, lo: Arr, p: int, b: int, dims: int, want_cov: bool
) -> tuple[float, ...]:
    """Fix b from pattern p's map ``x = L (d^2 - offset) + q`` and the upper triangle of
    ``L diag(var(d^2)) L^T`` (``var(d^2) = 4 d^2 s^2 + 2 s^4``; ``lo`` from :func:`outer_products`);
    missing (NaN) ranges count as 0."""
    x0, x1 = qw[p, 0], qw[p, 1]
    x2 = qw[p, 2] if dims == 3 else 0.0
    c00 = c01 = c02 = c11 = c12 = c22 = 0.0
    for i in range(lw.shape[2]):
        di = d[b, i]
        di = 0.0 if math.isnan(di) else di  # its column of L is 0
        sq = di * di - offset[i]
        x0 += lw[p, 0, i] * sq
        x1 += lw[p, 1, i] * sq
        if dims == 3:
            x2 += lw[p, 2, i] * sq
        if want_cov:
            s2 = sigma[b, i] * sigma[b, i] if di != 0.0 else 0.0
            v = (4.0 * di * di + 2.0 * s2) * s2
            c00 += lo[p, 0, i] * v
            c01 += lo[p, 1, i] * v
            c02 += lo[p, 2, i] * v
            c11 += lo[p, 3, i] * v
            c12 += lo[p, 4, i] * v
            c22 += lo[p, 5, i] * v
    return x0, x1, x2, c00, c01, c02, c11, c12, c22


@_kernel(parallel=True)
def finish_kernel(
    at: Arr,
    offset: Arr,
    origin: Arr,
    height: float,
    dims: int,
    d: Arr,
    sigma: Arr,
    used: Arr,
    x: Arr,
    mode: int,
    lin: tuple[Arr, Arr, Arr, Arr],
    pos: Arr,
    res: Arr,
    cost: Arr,
    n_used: Arr,
    cov: Arr,
    cond: Arr,
) -> None:
    """World positions, residuals (NaN where unused), chi-square cost and ranges used of every fix; the
    covariance (into cov (B, 3, 3), dims block) as ``mode`` says.

    ``mode`` INFORMATION: ``(J^T W J)^-1`` at x and its condition number (into cond). LINEAR: x is not
    read but formed from ``lin = (lw (P, dims, M), qw (P, dims), lo (P, 6, M), pattern (B,))`` (see
    :func:`_linear_row`),
    with its propagated covariance. GIVEN: cov and cond are not touched. A fix with NaN x gets NaN position,
    residuals, cost and covariance; its condition is that of the normal matrix at the origin (as in
    ``result.finish``). In 2-D mode the world z is ``height``.
    """
    m = at.shape[1]
    lw, qw, lo, pattern = lin
    # A scalar sigma (a zero-stride view) gives one weight for all ranges: no division per range.
    w0 = 1.0 / (sigma[0, 0] * sigma[0, 0]) if sigma.size and sigma.strides == (0, 0) else math.nan
    scalar = not math.isnan(w0)
    linear = mode == LINEAR  # passed as a variable: the literal True would compile _linear_row once more
    for b in numba.prange(pos.shape[0]):
        if linear:
            x0, x1, x2, l00, l01, l02, l11, l12, l22 = _linear_row(
                d, sigma, offset, lw, qw, lo, pattern[b], b, dims, linear
            )
        else:
            x0, x1, x2 = x[b, 0], x[b, 1], x[b, 2]
        failed = math.isnan(x0) or math.isnan(x1) or math.isnan(x2)
        if failed:
            x0 = x1 = x2 = 0.0
            pos[b, 0] = pos[b, 1] = pos[b, 2] = math.nan
        else:
            pos[b, 0], pos[b, 1] = x0 + origin[0], x1 + origin[1]
            pos[b, 2] = x2 + origin[2] if dims == 3 else height
        c00 = c01 = c02 = c11 = c12 = c22 = 0.0
        acc = 0.0
        n = 0
        for i in range(m):
            e0, e1, e2 = x0 - at[0, i], x1 - at[1, i], x2 - at[2, i]
            dist = math.sqrt(max(e0 * e0 + e1 * e1 + e2 * e2 + offset[i], 0.0))
            u = used[b, i]
            r = d[b, i] - dist if u else 0.0
            res[b, i] = r if u and not failed else math.nan
            if scalar:
                wi = w0 if u else 0.0
            else:
                s = sigma[b, i] if u else 1.0
                wi = 1.0 / (s * s) if u else 0.0
            n += 1 if u else 0
            acc += wi * r * r
            if mode == INFORMATION:
                inv = 1.0 / max(dist, MIN_DIST)
                q = wi * inv * inv
                c00 += q * e0 * e0
                c01 += q * e0 * e1
                c02 += q * e0 * e2
                c11 += q * e1 * e1
                c12 += q * e1 * e2
                c22 += q * e2 * e2
        n_used[b] = n
        cost[b] = math.nan if failed else acc
        if mode == GIVEN:
            continue
        if mode == INFORMATION:
            cond[b] = _cond(c00, c01, c02, c11, c12, c22, dims)
            if dims == 2:
                i00, i01, i02, i11, i12, i22 = _inv3(c00, c01, 0.0, c11, 0.0, 1.0)
                i22 = 0.0
            else:
                i00, i01, i02, i11, i12, i22 = _inv3(c00, c01, c02, c11, c12, c22)
        else:
            i00, i01, i02, i11, i12, i22 = l00, l01, l02, l11, l12, l22
        if failed:
            i00 = i01 = i02 = i11 = i12 = i22 = math.nan
        cov[b, 0, 0], cov[b, 0, 1], cov[b, 0, 2] = i00, i01, i02
        cov[b, 1, 0], cov[b, 1, 1], cov[b, 1, 2] = i01, i11, i12
        cov[b, 2, 0], cov[b, 2, 1], cov[b, 2, 2] = i02, i12, i22


@_kernel(parallel=True)
def linear_map_kernel(
    d: Arr, sigma: Arr, offset: Arr, lw: Arr, qw: Arr, lo: Arr, pattern: Arr, want_cov: bool, x: Arr, cov: Arr
) -> None:
    """:func:`_linear_row` for every fix: x (B, dims) and, with ``want_cov``, cov (B, dims, dims)."""
    dims = lw.shape[1]
    for b in numba.prange(d.shape[0]):
        x0, x1, x2, c00, c01, c02, c11, c12, c22 = _linear_row(
            d, sigma, offset, lw, qw, lo, pattern[b], b, dims, want_cov
        )
        x[b, 0], x[b, 1] = x0, x1
        if dims == 3:
            x[b, 2] = x2
        if want_cov:
            cov[b, 0, 0], cov[b, 0, 1], cov[b, 1, 0], cov[b, 1, 1] = c00, c01, c01, c11
            if dims == 3:
                cov[b, 0, 2], cov[b, 2, 0], cov[b, 1, 2], cov[b, 2, 1], cov[b, 2, 2] = c02, c02, c12, c12, c22


def _pattern_codes_numpy(valid: Arr, codes: Arr, seen: Arr) -> None:
    codes[:] = valid.astype(np.int64) @ (np.int64(1) << np.arange(valid.shape[1], dtype=np.int64))
    seen[codes] = True


@_kernel(parallel=True, small=_pattern_codes_numpy)
def pattern_codes_kernel(valid: Arr, codes: Arr, seen: Arr) -> None:
    """codes (B,) = sum_i valid[b, i] 2^i (M <= 20), and seen[code] = True for every code present
    (threads may set one flag at once: they all write True)."""
    for b in numba.prange(valid.shape[0]):
        c = 0
        for i in range(valid.shape[1]):
            if valid[b, i]:
                c |= 1 << i
        codes[b] = c
        seen[c] = True


def _lookup_numpy(table: Arr, keys: Arr, out: Arr) -> None:
    np.take(table, keys, out=out)


@_kernel(parallel=True, small=_lookup_numpy)
def lookup_kernel(table: Arr, keys: Arr, out: Arr) -> None:
    """out = table[keys] (a parallel gather)."""
    for b in numba.prange(keys.shape[0]):
        out[b] = table[keys[b]]


def _valid_ranges_numpy(d: Arr, valid: Arr) -> int:
    np.greater(d, 0.0, out=valid)
    valid &= d < math.inf
    return int(valid.size - np.count_nonzero(valid))


@_kernel(parallel=True, small=_valid_ranges_numpy)
def valid_ranges_kernel(d: Arr, valid: Arr) -> int:
    """valid = finite and positive ranges, for C-contiguous d and valid of one shape; returns how many are
    not."""
    flat, out = d.reshape(-1), valid.reshape(-1)
    bad = 0
    for j in numba.prange(flat.shape[0]):
        v = flat[j]
        ok = (v > 0.0) & (v < math.inf)
        out[j] = ok
        bad += 0 if ok else 1
    return bad


def _masked_copy_numpy(d: Arr, valid: Arr, out: Arr) -> None:
    np.copyto(out, np.where(valid, d, math.nan))


@_kernel(parallel=True, small=_masked_copy_numpy)
def masked_copy_kernel(d: Arr, valid: Arr, out: Arr) -> None:
    """out = d where valid, else NaN (C-contiguous arrays of one shape)."""
    src, keep, dst = d.reshape(-1), valid.reshape(-1), out.reshape(-1)
    for j in numba.prange(src.shape[0]):
        dst[j] = src[j] if keep[j] else math.nan


@_kernel(parallel=True)
def leverage_kernel(at: Arr, offset: Arr, d: Arr, w: Arr, x: Arr, out: Arr) -> None:
    """out (B, M) = ``r_i^2 w_i / (1 - h_ii)`` at x (B, 3), with the leverage
    ``h_ii = w_i u_i^T (J^T W J)^-1 u_i``; NaN where w is 0 (or x NaN), inf where ``h_ii >= 1``. In 2-D
    mode (z row of ``at`` 0, x z 0) the z block is the identity, as in :func:`lm_kernel`."""
    m = at.shape[1]
    for b in numba.prange(x.shape[0]):
        x0, x1, x2 = x[b, 0], x[b, 1], x[b, 2]
        c00, c01, c02, c11, c12, c22 = _normal(at, offset, d, w, b, x0, x1, x2)[:6]
        if c22 == 0.0:
            c22 = 1.0
        i00, i01, i02, i11, i12, i22 = _inv3(c00, c01, c02, c11, c12, c22)
        for i in range(m):
            wi = w[b, i]
            e0, e1, e2 = x0 - at[0, i], x1 - at[1, i], x2 - at[2, i]
            dist = math.sqrt(max(e0 * e0 + e1 * e1 + e2 * e2 + offset[i], 0.0))
            inv = 1.0 / max(dist, MIN_DIST)
            u0, u1, u2 = e0 * inv, e1 * inv, e2 * inv
            quad = u0 * (i00 * u0 + i01 * u1 + i02 * u2)
            quad += u1 * (i01 * u0 + i11 * u1 + i12 * u2)
            quad += u2 * (i02 * u0 + i12 * u1 + i22 * u2)
            free = 1.0 - wi * quad
            r = d[b, i] - dist
            if wi == 0.0 or math.isnan(free):
                out[b, i] = math.nan
            elif free <= 0.0:
                out[b, i] = math.inf
            else:
                out[b, i] = r * r * wi / free


def _row_counts_numpy(mask: Arr, out: Arr) -> None:
    out[:] = np.count_nonzero(mask, axis=1)


@_kernel(parallel=True, small=_row_counts_numpy)
def row_counts_kernel(mask: Arr, out: Arr) -> None:
    """out (B,) = number of True entries in each row of mask (B, M)."""
    for b in numba.prange(mask.shape[0]):
        n = 0
        for i in range(mask.shape[1]):
            n += 1 if mask[b, i] else 0
        out[b] = n


def row_counts(mask: npt.NDArray[np.bool_]) -> npt.NDArray[np.int64]:
    """(B,) True entries per row of a (B, M) mask (NumPy's axis-1 sum of narrow rows is ~10x slower)."""
    out = np.empty(mask.shape[0], dtype=np.int64)
    row_counts_kernel(mask, out)
    return out


def finite_rows(x: FloatArray) -> npt.NDArray[np.bool_]:
    """(B,) rows of x (B, D) without NaN or inf (one small matrix product instead of an axis-1 reduction)."""
    return np.asarray(np.isfinite(x @ np.ones(x.shape[1])), dtype=bool)


def as3(x: FloatArray) -> FloatArray:
    """(B, dims) internal unknowns as a contiguous (B, 3) array (z = 0 in 2-D mode); x itself if it is one."""
    if x.shape[1] == 3:
        return np.ascontiguousarray(x, dtype=np.float64)
    out = np.zeros((x.shape[0], 3))
    out[:, : x.shape[1]] = x
    return out
