"""The Zhang et al. 2025 ``Data_set/`` layout: read, check, write and convert it.

- :mod:`~uwbswarm.io.zhang.layout`: file and variable names, MATLAB classes and units (shared by reader and
  writer);
- :mod:`~uwbswarm.io.zhang.model` and :mod:`~uwbswarm.io.zhang.dataset`: the typed objects (environments,
  flights, per-point channels and flight stacks; static captures; the problems found);
- :mod:`~uwbswarm.io.zhang.reader` (with :mod:`~uwbswarm.io.zhang.crosscheck`): read and check a folder;
- :mod:`~uwbswarm.io.zhang.writer`: write one back in the authors' layout;
- :mod:`~uwbswarm.io.zhang.convert`: export tidy tables and TUM trajectories;
- :mod:`~uwbswarm.io.zhang.frames`: the few protocol calls the reader and writer need.

The headline names are re-exported (lazily) by :mod:`uwbswarm.io`; this package imports none of its modules,
so loading one (e.g. the layout) does not load the rest.
"""

__all__: list[str] = []
