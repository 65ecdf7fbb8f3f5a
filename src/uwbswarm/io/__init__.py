"""Dataset and table I/O: the Zhang 2025 Data_set layout (read, check, write, convert) and tidy range tables.

- :func:`read_dataset` / :func:`check_dataset` read a ``Data_set/`` folder into a :class:`ZhangDataset`
  (environments -> flights -> per-point :class:`PointChannel` and per-channel :class:`FlightStack`; static
  :class:`StaticCapture` tests), with every cross-check problem listed;
- :func:`write_dataset` writes one back in the authors' exact layout (the simulator's route to .mat files);
- :func:`convert_dataset` exports tidy CSV/Parquet tables and TUM trajectories;
- :class:`RangeTable`, :class:`Anchors`, :class:`InterRangeTable`, :class:`TruthTable` are the tidy tables;
- :mod:`uwbswarm.io.mat` reads MATLAB v5 and v7.3 files with MATLAB's shapes;
- the Zhang names live in the subpackage :mod:`uwbswarm.io.zhang` (layout, model, reader, writer, convert).
"""

import lazy_loader

# Names load on first use (the stub __init__.pyi lists them), so importing one part of the package, or
# the CLI, does not pay for all of it (numba, scipy, pandas, gtsam).
__getattr__, __dir__, __all__ = lazy_loader.attach_stub(__name__, __file__)
