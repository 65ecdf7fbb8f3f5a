"""Network calibration against NLOS links, moving nodes, unusable ranges and too few links."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from uwbswarm.calibration import calibrate_anchors, calibrate_network, static_parts
from uwbswarm.calibration.motion import BIN_S
from uwbswarm.calibration.network import reject_limits
from uwbswarm.calibration.network_model import _long_cauchy, _to_gauge
from uwbswarm.errors import GeometryError
from uwbswarm.io.tables import InterRangeTable

EXACT_M = 1e-6
#: Noisy recoveries are checked at 4 reported sigmas (a 6e-5 chance per coordinate of a false failure).
SIGMAS = 4.0
#: Range noise and ranges per link of the simulated networks: those of the TIERS links.
SIGMA_M = 0.05
PER_LINK = 50


def scene(seed: int, n: int = 8) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = np.zeros((n, 3))
    x[:, :2] = rng.uniform(0.0, 10.0, (n, 2))
    return x


def ranges(
    x: np.ndarray, delay: float, rng: np.random.Generator, repeat: int = PER_LINK
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a, b = np.triu_indices(len(x), 1)
    a, b = np.repeat(a, repeat), np.repeat(b, repeat)
    r = np.linalg.norm(x[a] - x[b], axis=1) + 2.0 * delay + rng.normal(0.0, SIGMA_M, len(a))
    return a, b, r


def rejected_pairs(cal: object) -> set[tuple[int, int]]:
    la, lb, rej = cal.link_a, cal.link_b, cal.rejected  # type: ignore[attr-defined]
    return {(int(i), int(j)) for i, j in zip(la[rej], lb[rej], strict=True)}


def test_reject_limits_are_one_sided_bonferroni_points() -> None:
    long, short = reject_limits(28)
    # One-sided normal points of 0.1 % / 28 and 0.01 % / 28.
    assert long == pytest.approx(3.97, abs=0.01) and short == pytest.approx(4.49, abs=0.01)
    assert reject_limits(100)[0] > long


def test_exact_ranges_with_times_are_recovered_and_nothing_moves() -> None:
    x = scene(20)
    a, b = np.triu_indices(8, 1)
    a, b = np.repeat(a, 40), np.repeat(b, 40)
    r = np.linalg.norm(x[a] - x[b], axis=1) + 0.3
    t = np.tile(np.linspace(0.0, 20.0, 40), 28)
    cal = calibrate_network(a, b, r, 8, dim=2, delays="common", t=t)
    np.testing.assert_allclose(cal.positions[:, :2], _to_gauge(x[:, :2], cal.gauge), atol=EXACT_M)
    assert not cal.moving.any() and np.isinf(cal.link_cut).all() and not cal.rejected.any()


@pytest.mark.parametrize("seed", [21, 22, 23])
def test_three_nlos_links_are_exactly_the_rejected_ones(seed: int) -> None:
    rng = np.random.default_rng(seed)
    x = scene(seed)
    a, b, r = ranges(x, 0.15, rng)
    # Two of the three share node 3: the case that masks one-at-a-time data snooping.
    bad = {(1, 3): 0.45, (3, 6): 0.9, (0, 5): 1.3}
    for (i, j), bias in bad.items():
        r[(a == i) & (b == j)] += bias
    cal = calibrate_network(a, b, r, 8, dim=2, delays="common")
    assert rejected_pairs(cal) == set(bad)
    want = _to_gauge(x[:, :2], cal.gauge)
    assert (np.abs(cal.positions[:, :2] - want) <= SIGMAS * cal.sigma[:, :2] + EXACT_M).all()
    assert any("rejected" in note and "3-6" in note for note in cal.notes)


@pytest.mark.parametrize("stray", [False, True])
@pytest.mark.parametrize("seed", [40, 50, 61])
def test_three_nlos_links_with_delays_per_node_are_found_together(seed: int, stray: bool) -> None:
    """With a delay per node a network of 8 has 7 links of redundancy, and one-at-a-time snooping let one
    of these three go (or took a good link for it) on each of these seeds; the search over sets finds all.
    ``stray``: a ninth node heard by one other only (left out: too few links) must not switch it off."""
    rng = np.random.default_rng(seed)
    x = scene(seed)
    delays = rng.uniform(0.05, 0.35, 8)
    a, b = np.triu_indices(8, 1)
    a, b = np.repeat(a, PER_LINK), np.repeat(b, PER_LINK)
    r = np.linalg.norm(x[a] - x[b], axis=1) + delays[a] + delays[b] + rng.normal(0.0, SIGMA_M, len(a))
    bad = {(1, 3): 0.45, (3, 6): 0.9, (0, 5): 1.3}
    for (i, j), bias in bad.items():
        r[(a == i) & (b == j)] += bias
    n = 8
    if stray:
        a, b = np.r_[a, np.zeros(PER_LINK, int)], np.r_[b, np.full(PER_LINK, 8)]
        r, n = np.r_[r, 3.0 + rng.normal(0.0, SIGMA_M, PER_LINK)], 9
    cal = calibrate_network(a, b, r, n, dim=2, delays="node")
    assert rejected_pairs(cal) == set(bad)
    assert cal.determined.tolist() == [True] * 8 + [False] * (n - 8)
    want = _to_gauge(x[:, :2], cal.gauge)
    ok = cal.determined
    assert (np.abs(cal.positions[ok, :2] - want) <= SIGMAS * cal.sigma[ok, :2] + EXACT_M).all()
    assert (np.abs(cal.delays[ok] - delays) <= SIGMAS * cal.delay_sigma[ok] + EXACT_M).all()


#: Simulated layouts (``benchmarks/bench_calibration.py`` section 1, seed 1, runs 3, 64 and 106: x, y,
#: delays and NLOS links) whose per-node delays absorbed their NLOS links: the fit bent until the misfit
#: was spread over every link, the scatter tau grew to cover it (0.11 m on run 106), and no link was
#: rejected at that tau. On run 64 the link tests also took back a 1.17 m NLOS link whose linearised
#: prediction passed, though the fit with it did not.
ABSORBED = {
    "run 3": (
        [8.15, 6.07, 0.01, 9.96, 1.72, 5.31, 0.47, 0.79],
        [2.58, 4.93, 4.23, 0.53, 0.18, 2.66, 0.93, 6.71],
        [0.09, 0.34, 0.2, 0.14, 0.32, 0.28, 0.15, 0.23],
        {(4, 5): 0.71, (2, 7): 0.98, (5, 7): 0.92},
    ),
    "run 64": (
        [6.87, 4.83, 7.0, 5.89, 3.2, 0.84, 2.05, 5.52],
        [1.22, 3.61, 8.87, 5.43, 8.38, 8.89, 9.09, 6.32],
        [0.3, 0.15, 0.13, 0.31, 0.05, 0.15, 0.13, 0.13],
        {(0, 4): 1.02, (0, 1): 1.17, (5, 7): 1.01},
    ),
    "run 106": (
        [1.48, 8.74, 9.87, 8.65, 6.57, 1.6, 8.91, 0.24],
        [6.97, 9.2, 7.5, 1.75, 0.79, 0.35, 7.32, 7.08],
        [0.23, 0.18, 0.2, 0.05, 0.18, 0.2, 0.09, 0.25],
        {(2, 7): 0.66, (0, 2): 0.5, (6, 7): 0.34},
    ),
}


@pytest.mark.parametrize("name", sorted(ABSORBED))
def test_nlos_links_that_per_node_delays_absorbed_are_found(name: str) -> None:
    """The explanation whose kept links fit at their own errors wins over the bent fit that keeps them all
    at a scatter beyond them."""
    xs, ys, delay, bad = ABSORBED[name]
    x = np.c_[xs, ys, np.zeros(8)]
    delays = np.array(delay)
    rng = np.random.default_rng(7)
    a, b = np.triu_indices(8, 1)
    a, b = np.repeat(a, PER_LINK), np.repeat(b, PER_LINK)
    r = np.linalg.norm(x[a] - x[b], axis=1) + delays[a] + delays[b] + rng.normal(0.0, SIGMA_M, len(a))
    for (i, j), bias in bad.items():
        r[(a == i) & (b == j)] += bias
    cal = calibrate_network(a, b, r, 8, dim=2, gauge=(0, 1, 2), delays="node")
    assert rejected_pairs(cal) == set(bad)
    want = _to_gauge(x[:, :2], cal.gauge)
    assert (np.abs(cal.positions[:, :2] - want) <= SIGMAS * cal.sigma[:, :2] + EXACT_M).all()
    assert cal.tau < SIGMA_M / np.sqrt(PER_LINK)


def test_clean_networks_lose_no_link() -> None:
    # The family-wise level is 0.1 % per network: ten clean networks keep every link.
    for seed in range(30, 40):
        rng = np.random.default_rng(seed)
        a, b, r = ranges(scene(seed), 0.2, rng)
        assert not calibrate_network(a, b, r, 8, dim=2, delays="common").rejected.any()


def test_the_robust_residual_is_one_sided_and_its_derivative_is_right() -> None:
    z = np.array([-30.0, -2.0, -1e-6, 0.0, 1e-6, 0.5, 2.0, 30.0])
    g, dg = _long_cauchy(z)
    # Short: the plain residual (quadratic cost); long: Cauchy's cost log(1 + z²).
    np.testing.assert_allclose(g[z <= 0], z[z <= 0])
    np.testing.assert_allclose(g[z > 0] ** 2, np.log1p(z[z > 0] ** 2), rtol=1e-12)
    step = 1e-7
    numeric = (_long_cauchy(z + step)[0] - _long_cauchy(z - step)[0]) / (2 * step)
    np.testing.assert_allclose(dg, numeric, rtol=1e-5, atol=1e-6)
    # A link 30 sigmas long pulls the fit less than one 2 sigmas long; 30 sigmas short pulls 15 times more.
    assert g[-1] * dg[-1] < g[-2] * dg[-2] and g[0] * dg[0] == pytest.approx(15 * g[1] * dg[1])


def moving_scene(seed: int) -> tuple[np.ndarray, pd.DataFrame, np.ndarray]:
    """8 nodes ranging for 30 s at about 6 Hz per link; nodes 2 and 5 drive off at 5 s (0.3 m/s)."""
    rng = np.random.default_rng(seed)
    x0 = scene(seed)[:, :2]
    v = np.zeros((8, 2))
    v[2], v[5] = [0.3, 0.1], [-0.2, 0.25]
    a, b = np.triu_indices(8, 1)
    rows = []
    for i, j in zip(a, b, strict=True):
        t = np.sort(rng.uniform(0.0, 30.0, 180))
        go = np.clip(t - 5.0, 0.0, None)[:, None]
        d = np.linalg.norm(x0[i] + go * v[i] - x0[j] - go * v[j], axis=1)
        rng_m = np.round((d + 0.2 + rng.normal(0.0, 0.03, len(t))) * 64.0) / 64.0  # 1/64 m steps
        rows.append(pd.DataFrame({"t": t, "node_a": i, "node_b": j, "range_m": rng_m}))
    return x0, pd.concat(rows, ignore_index=True), np.array([2, 5])


def test_moving_nodes_are_found_and_cut_before_they_move() -> None:
    x0, f, movers = moving_scene(50)
    parts = static_parts(f["t"], f["node_a"], f["node_b"], f["range_m"], 8)
    assert np.flatnonzero(parts.moving).tolist() == movers.tolist()
    # Found within two bins of the start of the motion, never before it.
    assert ((parts.moved_at[movers] >= 5.0) & (parts.moved_at[movers] <= 5.0 + 2 * BIN_S)).all()
    kept = f[parts.keep]
    moved = kept["node_a"].isin(movers) | kept["node_b"].isin(movers)
    assert kept.loc[moved, "t"].max() < 5.0
    assert parts.keep[~(f["node_a"].isin(movers) | f["node_b"].isin(movers)).to_numpy()].all()
    cal = calibrate_network(f["node_a"], f["node_b"], f["range_m"], 8, dim=2, delays="common", t=f["t"])
    assert cal.moving.tolist() == parts.moving.tolist()
    want = _to_gauge(x0, cal.gauge)
    assert (np.abs(cal.positions[:, :2] - want) <= SIGMAS * cal.sigma[:, :2] + EXACT_M).all()
    assert any("move" in note and "2, 5" in note for note in cal.notes)
    # Without the motion test the same ranges give a layout decimetres to metres off.
    blind = calibrate_network(
        f["node_a"], f["node_b"], f["range_m"], 8, dim=2, delays="common", t=f["t"], motion=False
    )
    assert np.sqrt(np.mean(np.sum((blind.positions[:, :2] - want) ** 2, axis=1))) > 0.2


def test_multipath_on_one_link_moves_no_node() -> None:
    x0, f, _ = moving_scene(51)
    f = f[f["t"] < 5.0].copy()  # nobody moves
    f["t"] *= 6.0
    link = (f["node_a"] == 1) & (f["node_b"] == 4)
    late = link & (f["t"] > 12.0)
    f.loc[late, "range_m"] += 0.4  # a reflected path takes over one link for the rest of the recording
    parts = static_parts(f["t"], f["node_a"], f["node_b"], f["range_m"], 8)
    assert not parts.moving.any() and parts.keep.all()
    k = int(np.flatnonzero((parts.link_a == 1) & (parts.link_b == 4))[0])
    assert parts.link_deviates[k] and parts.link_deviates.sum() == 1
    del x0


def test_unusable_ranges_are_left_out_and_counted() -> None:
    rng = np.random.default_rng(60)
    x = scene(60)
    a, b, r = ranges(x, 0.1, rng, repeat=20)
    r[[0, 5, 40]] = [np.nan, -1.0, 1e12]
    cal = calibrate_network(a, b, r, 8, dim=2, delays="common")
    assert cal.ranges_left_out == 3
    assert any("3 of" in note and "beyond 500 m" in note for note in cal.notes)
    want = _to_gauge(x[:, :2], cal.gauge)
    assert (np.abs(cal.positions[:, :2] - want) <= SIGMAS * cal.sigma[:, :2] + EXACT_M).all()


def test_too_few_links_give_an_error_naming_the_input() -> None:
    # Four nodes with per-node delays in 2-D: each node has 3 links, the need of a place and a delay,
    # but 6 links cannot fix 5 coordinates and 4 delays.
    x = scene(61, n=4)
    a, b = np.triu_indices(4, 1)
    r = np.linalg.norm(x[a] - x[b], axis=1) + 0.2
    frame = pd.DataFrame({"t": np.arange(6.0), "node_a": a + 1, "node_b": b + 1, "range_m": r})
    inter = InterRangeTable.from_frame(frame)
    with pytest.raises(GeometryError, match=r"^lab\.csv: .*(do not determine|nodes have)"):
        calibrate_anchors(inter, dim=2, delays="node", source="lab.csv")
    # A node with fewer links than unknowns is left out, and the note says how many it has.
    x = scene(62, n=7)
    a, b = np.triu_indices(7, 1)
    keep = ~(((a == 6) | (b == 6)) & (np.where(a == 6, b, a) > 0))
    r = np.linalg.norm(x[a] - x[b], axis=1)[keep] + 0.2
    cal = calibrate_network(a[keep], b[keep], r, 7, dim=2, delays="common")
    assert not cal.determined[6] and cal.determined[:6].all()
    assert any("6 has 1 links" in note for note in cal.notes)


def test_a_3d_calibration_of_a_planar_network_says_its_heights_are_not_determined() -> None:
    """Eight nodes on a floor, links biased by 0.05 m each: the 3-D fit lifts nodes off the plane to absorb
    the biases, and a planar layout fits the links as well (an F-test says so), so the plane is written;
    nodes at heights 0-4 m are not said to be planar."""
    import pandas as pd

    from uwbswarm.calibration import calibrate_anchors
    from uwbswarm.io.tables import InterRangeTable

    rng = np.random.default_rng(0)
    said = {}
    for name, z in (("solid", rng.uniform(0.0, 4.0, 8)), ("flat", np.zeros(8))):
        x = np.c_[rng.uniform(0.0, 10.0, (8, 2)), z]
        a, b = np.triu_indices(8, 1)
        aa, bb = np.repeat(a, 50), np.repeat(b, 50)
        link_bias = np.repeat(rng.normal(0.0, 0.05, len(a)), 50)
        r = np.linalg.norm(x[aa] - x[bb], axis=1) + 0.1 + link_bias + rng.normal(0.0, 0.05, len(aa))
        cols = {"t": 0.01 * np.arange(len(aa)), "node_a": aa + 1, "node_b": bb + 1, "range_m": r}
        table = pd.DataFrame(cols)
        cal = calibrate_anchors(InterRangeTable.from_frame(table), dim=3)
        said[name] = any(n.startswith("the heights are not determined") for n in cal.notes)
        if name == "flat":
            # Written as the plane, each free height with the deviation its links would not notice.
            assert cal.dim == 3 and np.all(cal.positions[:, 2] == 0.0)
            assert np.all((cal.sigma[:, 2] > 0.05) & (cal.sigma[:, 2] < 1.0))  # the gauge's too
            # A stated gauge holds for the plane written.
            fixed = calibrate_anchors(InterRangeTable.from_frame(table), dim=3, gauge=(4, 6, 7))
            assert fixed.gauge == (4, 6, 7) and np.allclose(fixed.positions[3], 0.0)
    assert said == {"solid": False, "flat": True}


def test_heights_written_as_a_plane_lie_within_their_sigmas() -> None:
    """Nodes 0-2 m apart in height over 10 x 10 m, links biased by 0.05 m: where the F-test writes the
    plane, each node's true height off the nodes' best-fit plane is within 3 of its sigma_z (the quartic
    bound alone, the other nodes held, left 27-34 % beyond 2 sigma)."""
    import pandas as pd

    from uwbswarm.calibration import calibrate_anchors
    from uwbswarm.io.tables import InterRangeTable

    ratios = []
    # Of seeds 0-7, 0, 1, 4, 5 and 6 write the plane (2, 3 and 7 do not), reading 1.73, 0.90, 1.32, 2.04
    # and 0.94: the two highest, the worst of the eight (2.04) among them, for time.
    for seed in (0, 5):
        rng = np.random.default_rng(100 + seed)
        x = np.c_[rng.uniform(0.0, 10.0, (8, 2)), rng.uniform(0.0, 2.0, 8)]
        a, b = np.triu_indices(8, 1)
        aa, bb = np.repeat(a, 50), np.repeat(b, 50)
        r = np.linalg.norm(x[aa] - x[bb], axis=1) + 0.1 + np.repeat(rng.normal(0.0, 0.05, len(a)), 50)
        r += rng.normal(0.0, 0.05, len(aa))
        table = pd.DataFrame(
            {"t": 0.01 * np.arange(len(aa)), "node_a": aa + 1, "node_b": bb + 1, "range_m": r}
        )
        cal = calibrate_anchors(InterRangeTable.from_frame(table), dim=3)
        assert any("Written as the plane" in n for n in cal.notes), seed
        c = x - x.mean(axis=0)
        h = np.abs(c @ np.linalg.svd(c)[2][2])
        ratios.append(h / cal.sigma[:, 2])
    assert np.concatenate(ratios).max() < 3.0
