"""uwbswarm.analysis: error metrics, the papers' analyses and figures, the static HTML report.

- :mod:`~uwbswarm.analysis.metrics`: the Zhang et al. per-axis RMS sqrt(|e|^2/3), 3-D / XY / Z errors,
  summaries (mean, median, p95), CDFs, CEP50/CEP95;
- :mod:`~uwbswarm.analysis.evaluate`: any fixes table against a truth table (``uwbswarm evaluate``);
- :mod:`~uwbswarm.analysis.ranging_errors`: static ranging tests (Zhang Figs. 9-10);
- :mod:`~uwbswarm.analysis.flights`, :mod:`~uwbswarm.analysis.campaign`: every positioning method on a
  Zhang-layout dataset, preprocessing, the CRLB, formation keeping (Fig. 11);
- :mod:`~uwbswarm.analysis.seed001`: the TIERS experiments (Xianjia et al. Figs. 3-6);
- :mod:`~uwbswarm.analysis.report`, :mod:`~uwbswarm.analysis.figures`: the report folder and its figures
  (matplotlib, imported only when a figure is drawn); :mod:`~uwbswarm.analysis.flight_figures`: the
  trajectories, formation snapshots and error along a flight that open each flight's section;
- :mod:`~uwbswarm.analysis.run_plots`: the quick-look plots of ``evaluate --plot`` and ``solve --plot``;
- :func:`run_demo` and :func:`run_validate`: ``uwbswarm demo`` and ``uwbswarm validate``.

Every name loads on first use, so the light parts (metrics, evaluate) do not pull in the simulator.
"""

import lazy_loader

# Names load on first use (the stub __init__.pyi lists them), so importing one part of the package, or
# the CLI, does not pay for all of it (numba, scipy, pandas, gtsam).
__getattr__, __dir__, __all__ = lazy_loader.attach_stub(__name__, __file__)
