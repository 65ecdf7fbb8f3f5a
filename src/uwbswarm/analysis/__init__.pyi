"""Type stub of the lazily loaded package (its names load on first use; see ``__init__.py``)."""

from .align import Alignment, AlignMode, fit_alignment, interpolate_truth, match_truth
from .demo import DemoResult, run_demo
from .evaluate import Evaluation, evaluate_fixes, evaluation_text, metrics_table, write_evaluation_report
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
    "AlignMode",
    "Alignment",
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
    "evaluation_text",
    "fit_alignment",
    "interpolate_truth",
    "match_truth",
    "metrics_table",
    "run_demo",
    "run_validate",
    "summarize",
    "write_evaluation_report",
]
