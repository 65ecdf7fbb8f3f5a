"""uwbswarm.pipeline: any range table to any estimator to one estimate type.

- :func:`solve_ranges`: the solve pipeline behind ``uwbswarm solve`` (per-epoch fixes, time-windowed fixes
  of asynchronous ranges, the joint cluster solve, the per-range trackers and smoothers);
- :class:`SolveOptions`, :class:`TrackMode`, :class:`ChannelMode`: what it may be told.
"""

import lazy_loader

# Names load on first use (the stub __init__.pyi lists them), so that the CLI starts at once.
__getattr__, __dir__, __all__ = lazy_loader.attach_stub(__name__, __file__)
