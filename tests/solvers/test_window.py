"""latest_in_window and link_intervals: hand-made cases of the per-fix snapshot of asynchronous ranges."""

from __future__ import annotations

import numpy as np
import pytest

from uwbswarm.errors import ConfigError
from uwbswarm.solvers.window import latest_in_window, link_intervals

# Times here are binary fractions, so that T - max_age is exact and the boundary is tested exactly.
EXACT = 0.0


def test_window_boundary_is_open_below_and_closed_above() -> None:
    # One link with ranges at 0.5 s (value 1) and 1.0 s (value 2); max_age 0.5 s.
    times, links, values = [0.5, 1.0], [0, 0], [1.0, 2.0]
    query = [0.25, 0.5, 0.75, 0.875, 1.0, 1.25, 1.5, 1.75]
    out = latest_in_window(times, links, values, query, 1, 0.5)
    assert out.shape == (len(query), 1)
    # T=0.25: nothing yet; T=0.5: t=0.5 <= T; T=1.0: t=1.0 wins; T=1.5: 1.5 - 0.5 = 1.0 is not < 1.0.
    expected = [np.nan, 1.0, 1.0, 1.0, 2.0, 2.0, np.nan, np.nan]
    np.testing.assert_array_equal(out[:, 0], expected)


def test_newest_range_wins_and_input_order_does_not_matter() -> None:
    times = np.array([0.25, 0.75, 0.5, 0.875, 0.125])
    links = np.array([1, 1, 1, 0, 1])
    values = np.array([10.0, 30.0, 20.0, 7.0, 5.0])
    query = np.array([0.625, 1.0])
    out = latest_in_window(times, links, values, query, 3, 1.0)
    np.testing.assert_array_equal(out, [[np.nan, 20.0, np.nan], [7.0, 30.0, np.nan]])
    perm = np.random.default_rng(3).permutation(len(times))
    shuffled = latest_in_window(times[perm], links[perm], values[perm], query[::-1], 3, 1.0)
    np.testing.assert_array_equal(shuffled, out[::-1])


def test_a_range_after_the_query_time_is_never_used() -> None:
    out = latest_in_window([2.0], [0], [4.0], [1.0, 1.5, 2.0], 1, 10.0)
    np.testing.assert_array_equal(out[:, 0], [np.nan, np.nan, 4.0])


def test_no_ranges_gives_all_nan() -> None:
    out = latest_in_window([], [], [], [0.0, 1.0], 4, 0.5)
    assert out.shape == (2, 4) and np.isnan(out).all()
    assert latest_in_window([0.0], [0], [1.0], [], 1, 0.5).shape == (0, 1)


@pytest.mark.parametrize("max_age", [0.0, -0.1, float("nan")])
def test_invalid_max_age(max_age: float) -> None:
    with pytest.raises(ConfigError, match="window max_age must be positive"):
        latest_in_window([0.0], [0], [1.0], [0.0], 1, max_age)


def test_link_index_above_range() -> None:
    with pytest.raises(ConfigError, match=r"link index 2 outside 0\.\.1"):
        latest_in_window([0.0, 0.5], [0, 2], [1.0, 2.0], [0.5], 2, 1.0)


def test_negative_link_index_is_named() -> None:
    with pytest.raises(ConfigError, match=r"link index -1 outside 0\.\.1"):
        latest_in_window([0.0, 0.5], [0, -1], [1.0, 2.0], [0.5], 2, 1.0)


def test_link_intervals_pool_each_links_own_intervals() -> None:
    # Link 0 at 0, 0.5, 1.5; link 1 at 0.25, 0.375 (given shuffled): intervals 0.5, 1.0 and 0.125.
    dt = link_intervals([1.5, 0.25, 0.0, 0.375, 0.5], [0, 1, 0, 1, 0])
    np.testing.assert_allclose(np.sort(dt), [0.125, 0.5, 1.0], atol=EXACT)
    assert link_intervals([0.0], [0]).shape == (0,)


@pytest.mark.parametrize("t_base", [0.0, 1.679674649e9])
def test_vectorised_search_equals_the_per_link_loop(monkeypatch: pytest.MonkeyPatch, t_base: float) -> None:
    """Small calls take one vectorised search; it gives exactly the per-link loop's answer, with ranges at a
    query's own time (a live frame), empty links, absolute (ROS) times and queries before any range."""
    import uwbswarm.solvers.window as window

    rng = np.random.default_rng(3)
    t = t_base + np.round(rng.uniform(0, 20, 600), 3)
    links = rng.integers(0, 9, 600)
    links[links == 4] = 5  # link 4 never ranges
    v = rng.uniform(1, 30, 600)
    query = np.concatenate([t_base + np.array([-1.0, 0.0]), t[::37], t_base + rng.uniform(0, 21, 40)])
    fast = window.latest_in_window(t, links, v, query, 9, 0.25)
    monkeypatch.setattr(window, "_VECTOR_CELLS", 0)
    slow = window.latest_in_window(t, links, v, query, 9, 0.25)
    np.testing.assert_array_equal(fast, slow)
    assert np.isnan(fast[:, 4]).all() and np.isfinite(fast[2:]).any()
