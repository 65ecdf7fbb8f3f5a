"""uwbswarm.analysis: error metrics, the papers' analyses and figures, the static HTML report.

- :mod:`~uwbswarm.analysis.metrics`: the Zhang et al. per-axis RMS sqrt(|e|^2/3), 3-D / XY / Z errors,
  summaries (mean, median, p95), CDFs, CEP50/CEP95;
- :mod:`~uwbswarm.analysis.evaluate`: any fixes table against a truth table (``uwbswarm evaluate``);
- :mod:`~uwbswarm.analysis.ranging_errors`: static ranging tests (Zhang Figs. 9-10);
- :mod:`~uwbswarm.analysis.flights`, :mod:`~uwbswarm.analysis.campaign`: every positioning method on a
  Zhang-layout dataset, preprocessing, the CRLB, formation keeping (Fig. 11);
- :mod:`~uwbswarm.analysis.seed001`: the TIERS experiments (Xianjia et al. Figs. 3-6);
- :mod:`~uwbswarm.analysis.report`, :mod:`~uwbswarm.analysis.figures`: the report folder and its figures
  (matplotlib, imported only when a figure is drawn);
- :func:`run_demo` and :func:`run_validate`: ``uwbswarm demo`` and ``uwbswarm validate``.

Heavy submodules (demo, validate, the simulator behind them) are imported on first use of their names.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from uwbswarm.analysis.evaluate import Evaluation, evaluate_fixes, metrics_table, write_evaluation_report
from uwbswarm.analysis.metrics import (
    ErrorSummary,
    Metric,
    PositionMetrics,
    ecdf,
    error_3d,
    error_authors,
    error_xy,
    error_z,
    errors,
    evaluate_positions,
    summarize,
)
from uwbswarm.analysis.report import ReportBuilder, ReportPaths, Table

if TYPE_CHECKING:
    from uwbswarm.analysis.demo import DemoResult, run_demo
    from uwbswarm.analysis.validate import ValidateResult, run_validate

__all__ = [
    "DemoResult",
    "ErrorSummary",
    "Evaluation",
    "Metric",
    "PositionMetrics",
    "ReportBuilder",
    "ReportPaths",
    "Table",
    "ValidateResult",
    "ecdf",
    "error_3d",
    "error_authors",
    "error_xy",
    "error_z",
    "errors",
    "evaluate_fixes",
    "evaluate_positions",
    "metrics_table",
    "run_demo",
    "run_validate",
    "summarize",
    "write_evaluation_report",
]

_LAZY = {
    "DemoResult": "uwbswarm.analysis.demo",
    "run_demo": "uwbswarm.analysis.demo",
    "ValidateResult": "uwbswarm.analysis.validate",
    "run_validate": "uwbswarm.analysis.validate",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'uwbswarm.analysis' has no attribute {name!r}")
