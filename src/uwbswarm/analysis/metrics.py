"""Position error metrics: the Zhang et al. per-axis RMS, 3-D, horizontal and vertical errors, summaries.

Every function works on batches. Estimates and truth are arrays of the same shape ``(..., 3)`` in metres;
a sample whose estimate or truth has a NaN coordinate is a *missing fix*: it gets a NaN error and the
summaries count it apart (``n_missing``) instead of dropping it silently.

==========  ==========================================================  =================================
metric      per-sample value, e = p_hat - p (m)                         source
==========  ==========================================================  =================================
``authors`` sqrt(|e|^2 / 3), an RMS over the three axes                  Zhang et al. 2025, Eq. 10
``3d``      |e|                                                          Euclidean error
``xy``      sqrt(e_x^2 + e_y^2)                                          horizontal (planar) error
``z``       |e_z|                                                        vertical error
==========  ==========================================================  =================================

CEP50 / CEP95 are the empirical 50 % / 95 % quantiles of the horizontal error (the radius of the circle that
holds that share of the fixes); SEP50 / SEP95 are the same for the 3-D error (spherical).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray
from uwbswarm.errors import ConfigError, GeometryError

__all__ = [
    "ErrorSummary",
    "Metric",
    "PositionMetrics",
    "ecdf",
    "error_3d",
    "error_authors",
    "error_xy",
    "error_z",
    "errors",
    "evaluate_positions",
    "summarize",
]


class Metric(enum.Enum):
    """A per-sample position error metric (see the module table)."""

    AUTHORS = "authors"
    E3D = "3d"
    XY = "xy"
    Z = "z"

    @classmethod
    def parse(cls, value: str | Metric) -> Metric:
        """Accept a member or its string value; the error lists the valid values."""
        if isinstance(value, Metric):
            return value
        try:
            return cls(str(value).lower())
        except ValueError:
            valid = ", ".join(m.value for m in cls)
            raise ConfigError(f"unknown metric {value!r}; expected one of {valid}") from None


def _diff(estimate: npt.ArrayLike, truth: npt.ArrayLike) -> FloatArray:
    est = np.asarray(estimate, dtype=np.float64)
    tru = np.asarray(truth, dtype=np.float64)
    if est.shape != tru.shape or est.ndim == 0 or est.shape[-1] != 3:
        raise GeometryError(
            f"estimate has shape {est.shape} and truth {tru.shape}; "
            "expected the same shape (..., 3) in metres"
        )
    return est - tru


def error_authors(estimate: npt.ArrayLike, truth: npt.ArrayLike) -> FloatArray:
    """Zhang et al. Eq. 10: sqrt(|p_hat - p|^2 / 3), shape ``(...,)`` in m; NaN for missing fixes."""
    e = _diff(estimate, truth)
    return np.asarray(np.sqrt(np.sum(e * e, axis=-1) / 3.0), dtype=np.float64)


def error_3d(estimate: npt.ArrayLike, truth: npt.ArrayLike) -> FloatArray:
    """Euclidean error |p_hat - p|, shape ``(...,)`` in m."""
    e = _diff(estimate, truth)
    return np.asarray(np.sqrt(np.sum(e * e, axis=-1)), dtype=np.float64)


def error_xy(estimate: npt.ArrayLike, truth: npt.ArrayLike) -> FloatArray:
    """Horizontal error sqrt(e_x^2 + e_y^2), shape ``(...,)`` in m."""
    e = _diff(estimate, truth)
    return np.hypot(e[..., 0], e[..., 1])


def error_z(estimate: npt.ArrayLike, truth: npt.ArrayLike) -> FloatArray:
    """Vertical error |e_z|, shape ``(...,)`` in m."""
    e = _diff(estimate, truth)
    return np.abs(e[..., 2])


_FUNCS = {
    Metric.AUTHORS: error_authors,
    Metric.E3D: error_3d,
    Metric.XY: error_xy,
    Metric.Z: error_z,
}


def errors(
    estimate: npt.ArrayLike, truth: npt.ArrayLike, metric: str | Metric = Metric.AUTHORS
) -> FloatArray:
    """Per-sample error under ``metric``, shape ``(...,)`` in m."""
    return _FUNCS[Metric.parse(metric)](estimate, truth)


@dataclass(frozen=True, slots=True)
class ErrorSummary:
    """Summary statistics of a set of non-negative errors (m).

    ``count`` is the number of finite samples the statistics use; ``n_missing`` the NaN ones left out.
    All statistics are NaN when ``count`` is 0.
    """

    count: int
    n_missing: int
    mean: float
    rmse: float
    median: float
    p95: float
    max: float

    def as_dict(self) -> dict[str, float | int]:
        """Plain dictionary for JSON or table output."""
        return {
            "count": self.count,
            "n_missing": self.n_missing,
            "mean": self.mean,
            "rmse": self.rmse,
            "median": self.median,
            "p95": self.p95,
            "max": self.max,
        }


def summarize(values: npt.ArrayLike) -> ErrorSummary:
    """Mean, RMS, median, 95th percentile and maximum of the finite entries of ``values`` (any shape, m).

    Percentiles use numpy's default linear interpolation between order statistics.
    """
    v = np.asarray(values, dtype=np.float64).ravel()
    ok = np.isfinite(v)
    x = v[ok]
    n_missing = int(v.size - x.size)
    if x.size == 0:
        nan = float("nan")
        return ErrorSummary(0, n_missing, nan, nan, nan, nan, nan)
    return ErrorSummary(
        count=int(x.size),
        n_missing=n_missing,
        mean=float(np.mean(x)),
        rmse=float(np.sqrt(np.mean(x * x))),
        median=float(np.median(x)),
        p95=float(np.percentile(x, 95.0)),
        max=float(np.max(x)),
    )


def ecdf(values: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Empirical CDF of the finite entries: sorted values ``(n,)`` and probabilities ``i / n``, i = 1..n."""
    v = np.asarray(values, dtype=np.float64).ravel()
    x = np.sort(v[np.isfinite(v)])
    p = np.arange(1, x.size + 1, dtype=np.float64) / max(x.size, 1)
    return x, p


def _quantile(x: FloatArray, q: float) -> float:
    x = x[np.isfinite(x)]
    return float(np.quantile(x, q)) if x.size else float("nan")


@dataclass(frozen=True, slots=True)
class PositionMetrics:
    """Every metric of one set of fixes against truth.

    Attributes
    ----------
    authors, e3d, xy, z : ErrorSummary
        Summaries of the per-sample errors of the module table (m).
    cep50, cep95 : float
        50 % and 95 % quantiles of the horizontal error (m).
    sep50, sep95 : float
        50 % and 95 % quantiles of the 3-D error (m).
    bias : (3,) float64
        Mean error vector e = p_hat - p over the finite samples (m).
    """

    authors: ErrorSummary
    e3d: ErrorSummary
    xy: ErrorSummary
    z: ErrorSummary
    cep50: float
    cep95: float
    sep50: float
    sep95: float
    bias: FloatArray

    def summary(self, metric: str | Metric) -> ErrorSummary:
        """The summary of one metric."""
        m = Metric.parse(metric)
        return {Metric.AUTHORS: self.authors, Metric.E3D: self.e3d, Metric.XY: self.xy, Metric.Z: self.z}[m]

    def as_dict(self) -> dict[str, object]:
        """Nested plain dictionary for JSON output."""
        return {
            "authors": self.authors.as_dict(),
            "3d": self.e3d.as_dict(),
            "xy": self.xy.as_dict(),
            "z": self.z.as_dict(),
            "cep50": self.cep50,
            "cep95": self.cep95,
            "sep50": self.sep50,
            "sep95": self.sep95,
            "bias": [float(b) for b in self.bias],
        }


def evaluate_positions(estimate: npt.ArrayLike, truth: npt.ArrayLike) -> PositionMetrics:
    """All metrics of ``estimate`` against ``truth``, both ``(..., 3)`` in m (NaN rows = missing fixes)."""
    e = _diff(estimate, truth).reshape(-1, 3)
    e3 = np.sqrt(np.sum(e * e, axis=1))
    exy = np.hypot(e[:, 0], e[:, 1])
    ok = np.isfinite(e).all(axis=1)
    bias = e[ok].mean(axis=0) if ok.any() else np.full(3, np.nan)
    return PositionMetrics(
        authors=summarize(e3 / np.sqrt(3.0)),
        e3d=summarize(e3),
        xy=summarize(exy),
        z=summarize(np.abs(e[:, 2])),
        cep50=_quantile(exy, 0.5),
        cep95=_quantile(exy, 0.95),
        sep50=_quantile(e3, 0.5),
        sep95=_quantile(e3, 0.95),
        bias=np.asarray(bias, dtype=np.float64),
    )
