"""Type stub of the lazily loaded package (its names load on first use; see ``__init__.py``)."""

from .demo import DemoResult, run_demo
from .evaluate import Evaluation, evaluate_fixes, metrics_table, write_evaluation_report
from .metrics import (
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
from .report import ReportBuilder, ReportPaths, Table
from .validate import ValidateResult, run_validate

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
