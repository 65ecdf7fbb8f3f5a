"""uwbswarm.live: real-time positioning from a LinkTrack stream, and its outputs.

bytes (serial port, pseudo-terminal, ``replay:capture.bin``: :mod:`~uwbswarm.live.sources`) -> frames
(:class:`~uwbswarm.protocol.StreamDecoder`) -> ranges (:mod:`~uwbswarm.live.ranges`) -> fixes (batched robust
solve, or with ``coop`` the joint cluster solve over the tags heard within a short window; with tracking, the
per-range tracker that ``uwbswarm solve --track ekf`` runs: :mod:`~uwbswarm.live.estimate`,
:class:`~uwbswarm.tracking.stream.StreamTracker`) -> sinks (terminal table, newline-delimited JSON on a
stream or UDP: :mod:`~uwbswarm.live.sinks`; MAVLink: :mod:`~uwbswarm.live.mavlink`; the web view:
:mod:`~uwbswarm.live.server`). :class:`Pipeline` does one chunk at a time; :func:`run_live` is the loop.

The web view (:class:`~uwbswarm.live.server.WebView`) is imported on demand, since it pulls in the web stack.
"""

import lazy_loader

# Names load on first use (the stub __init__.pyi lists them), so importing one part of the package, or
# the CLI, does not pay for all of it (numba, scipy, pandas, gtsam).
__getattr__, __dir__, __all__ = lazy_loader.attach_stub(__name__, __file__)
