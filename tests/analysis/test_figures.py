"""The error histograms of the reports: bins from 0, the tail beyond the shared span counted."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import numpy as np

from uwbswarm.analysis.figures import fig_error_histograms


def test_histogram_bins_start_at_zero_and_count_the_tail() -> None:
    rng = np.random.default_rng(2)
    errors = np.r_[rng.uniform(0.3, 0.6, 200), [4.2, 4.3, 5.0, 6.0, 7.0]]  # a tail past the 98th percentile
    fig = fig_error_histograms({"LS": errors})
    ax = fig.axes[0]
    (bars,) = ax.patches
    values, edges, _ = bars.get_data()
    assert edges[0] == 0.0 and edges[-1] >= np.percentile(errors, 98) - 1e-12
    # Every error at or under the top edge is in a bar (before, the span was cut at 0.3 m under its top and
    # those fixes piled into the last bar), and the rest is said.
    kept = int(np.sum(errors <= edges[-1]))
    assert int(values.sum()) == kept
    assert any(t.get_text() == f"{errors.size - kept} beyond {edges[-1]:.2g} m" for t in ax.texts)
