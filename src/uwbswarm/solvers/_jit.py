"""The decorator of the compiled loops of :mod:`uwbswarm.solvers` (numba): cached builds, a serial build for
small batches, the threading layer and its lock, and the one-time notice of a first compile.

The loops themselves are in :mod:`uwbswarm.solvers._kernels` (the per-fix solver loops),
:mod:`uwbswarm.solvers._elementwise` (array passes), :mod:`uwbswarm.solvers._exclusion` (the subset
rounds) and :mod:`uwbswarm.solvers._profile` (the cost-profile scan); tests and benchmarks set
:data:`SERIAL_BELOW` here to choose the build.
"""

from __future__ import annotations

import functools
import logging
import os
import threading
import types
from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba
import numpy as np

__all__ = ["PARALLEL_LAYER", "SERIAL_BELOW", "_kernel"]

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
