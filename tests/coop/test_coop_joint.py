"""Joint cluster solver: exact recovery, Jacobian, normal equations, observability, robustness, bad inputs."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from coop_scenes import BOX, cluster, exact_ranges
from hypothesis import given, settings
from hypothesis import strategies as st

from uwbswarm.coop import (
    ClusterStatus,
    Loss,
    build_links,
    cluster_jacobian,
    cluster_residuals,
    links_from_edges,
    solve_cluster,
    solve_cluster_links,
)
from uwbswarm.coop._normal import NormalEquations
from uwbswarm.errors import ConfigError, GeometryError
from uwbswarm.geometry import central_difference_jacobian, network_crlb
from uwbswarm.solvers.loss import irls_weights

ATOL_M = 1e-7
JAC_ATOL = 1e-6
COV_RTOL = 1e-6


@settings(deadline=None, max_examples=40)
@given(seed=st.integers(0, 2**31 - 1), k=st.integers(1, 9))
def test_noise_free_ranges_are_recovered(seed: int, k: int) -> None:
    rng = np.random.default_rng(seed)
    p = cluster(rng, k)
    d, q = exact_ranges(BOX, p)
    fix = solve_cluster(BOX, d, q, x0=p + rng.normal(0.0, 0.5, p.shape))
    assert fix.converged
    np.testing.assert_allclose(fix.positions, p, atol=ATOL_M)
    assert np.all(fix.status == ClusterStatus.OK)


def test_rigid_motion_and_anchor_order_invariance() -> None:
    rng = np.random.default_rng(3)
    p = cluster(rng, 6)
    d, q = exact_ranges(BOX, p)
    d = d + rng.normal(0, 0.1, d.shape)
    x0 = p + rng.normal(0, 0.3, p.shape)
    base = solve_cluster(BOX, d, q, x0=x0)
    rot, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    shift = np.array([100.0, -40.0, 7.0])
    moved = solve_cluster(BOX @ rot.T + shift, d, q, x0=x0 @ rot.T + shift)
    np.testing.assert_allclose(moved.positions, base.positions @ rot.T + shift, atol=1e-6)
    perm = rng.permutation(BOX.shape[0])
    permuted = solve_cluster(BOX[perm], d[:, perm], q, x0=x0)
    np.testing.assert_allclose(permuted.positions, base.positions, atol=1e-8)


def test_jacobian_matches_central_differences() -> None:
    rng = np.random.default_rng(5)
    p = cluster(rng, 5)
    d, q = exact_ranges(BOX, p)
    links = build_links(BOX, d + 0.3, q, sigma=0.2)
    x = p + rng.normal(0, 0.4, p.shape)
    _u, jac = cluster_jacobian(x, links)
    num = central_difference_jacobian(lambda v: cluster_residuals(v.reshape(-1, 3), links), x.ravel())
    np.testing.assert_allclose(jac.toarray(), num, atol=JAC_ATOL)


def test_block_assembly_equals_sparse_product() -> None:
    rng = np.random.default_rng(6)
    p = cluster(rng, 7)
    d, q = exact_ranges(BOX, p)
    q[0, 3] = q[3, 0] = np.nan
    links = build_links(BOX, d + rng.normal(0, 0.5, d.shape), q, sigma=0.1)
    x = p + rng.normal(0, 0.2, p.shape)
    ne = NormalEquations.from_links(links)
    u, ga, gi = ne.gradients(x)
    w = irls_weights(u, Loss.HUBER, 1.345)
    data, g = ne.assemble(u, ga, gi, w)
    _u, jac = cluster_jacobian(x, links)
    wj = sp.diags(w) @ jac
    np.testing.assert_allclose(ne.matrix(data).toarray(), (jac.T @ wj).toarray(), atol=1e-9)
    np.testing.assert_allclose(g, wj.T @ u, atol=1e-9)


def test_uav_with_two_anchors_is_located_through_neighbours() -> None:
    rng = np.random.default_rng(8)
    p = cluster(rng, 5)
    d, q = exact_ranges(BOX, p)
    d[0, 2:] = np.nan  # UAV 0 hears only two anchors
    alone = solve_cluster(BOX, d, None, x0=p + 0.2)
    assert alone.status[0] == ClusterStatus.UNOBSERVABLE
    assert np.all(np.isnan(alone.positions[0]))
    assert np.all(np.isnan(alone.covariance[0]))
    assert np.all(alone.status[1:] == ClusterStatus.OK)
    joint = solve_cluster(BOX, d, q, x0=p + rng.normal(0, 0.3, p.shape))
    np.testing.assert_allclose(joint.positions, p, atol=ATOL_M)
    assert joint.n_anchor[0] == 2 and joint.n_inter[0] == 4


def test_no_anchor_ranges_at_all_is_unobservable() -> None:
    rng = np.random.default_rng(9)
    p = cluster(rng, 4)
    _d, q = exact_ranges(BOX, p)
    fix = solve_cluster(BOX, np.full((4, 8), np.nan), q, x0=p)
    assert np.all(fix.status == ClusterStatus.UNOBSERVABLE)


def test_exact_covariance_equals_network_crlb_at_truth() -> None:
    rng = np.random.default_rng(10)
    p = cluster(rng, 6)
    d, q = exact_ranges(BOX, p)
    d[:, 4:] = np.nan
    sa = np.where(np.isfinite(d), 0.1, np.nan)
    si = np.full((6, 6), 0.05)
    fix = solve_cluster(BOX, d, q, x0=p, sigma=0.1, sigma_inter=0.05)
    bound = network_crlb(BOX, p, sa, si)
    np.testing.assert_allclose(fix.covariance, bound.covariance, rtol=COV_RTOL, atol=1e-12)
    block = solve_cluster(BOX, d, q, x0=p, sigma=0.1, sigma_inter=0.05, covariance="block")
    # The conditional (block) covariance never exceeds the marginal one.
    assert np.all(np.trace(block.covariance, axis1=1, axis2=2) <= np.trace(fix.covariance, axis1=1, axis2=2))


def test_robust_loss_resists_outliers() -> None:
    rng = np.random.default_rng(11)
    errs = {"l2": [], "huber": [], "tukey": []}
    for _ in range(20):
        p = cluster(rng, 6)
        d, q = exact_ranges(BOX, p)
        d = d + rng.normal(0, 0.1, d.shape)
        bad = rng.random(d.shape) < 0.1
        d[bad] += rng.uniform(2.0, 6.0, int(bad.sum()))  # NLOS: always long
        q = q + rng.normal(0, 0.1, q.shape)
        for loss, acc in errs.items():
            x0 = solve_cluster(BOX, d, q, x0=p + 0.5, loss="huber").positions
            fix = solve_cluster(BOX, d, q, x0=x0, loss=loss)
            acc.append(float(np.sqrt(np.mean((fix.positions - p) ** 2))))
    assert np.mean(errs["tukey"]) < 0.6 * np.mean(errs["l2"])
    assert np.mean(errs["huber"]) < np.mean(errs["l2"])


def test_direct_and_cg_agree_and_edge_list_equals_matrix() -> None:
    rng = np.random.default_rng(12)
    p = cluster(rng, 9)
    d, q = exact_ranges(BOX, p)
    d = d + rng.normal(0, 0.1, d.shape)
    q = q + rng.normal(0, 0.1, q.shape)
    q = np.triu(q, 1)
    q[q == 0] = np.nan
    x0 = p + rng.normal(0, 0.3, p.shape)
    a = solve_cluster(BOX, d, q, x0=x0, linear_solver="direct")
    b = solve_cluster(BOX, d, q, x0=x0, linear_solver="cg")
    np.testing.assert_allclose(a.positions, b.positions, atol=1e-6)
    iu, ju = np.nonzero(np.isfinite(q))
    links = links_from_edges(BOX, d, np.stack([iu, ju], 1), q[iu, ju], sigma=0.1, sigma_inter=0.1)
    c = solve_cluster_links(links, x0=x0)
    np.testing.assert_allclose(a.positions, c.positions, atol=1e-9)


def test_efficiency_against_network_crlb() -> None:
    """Seeded MC (small): RMS error within 10 % of the network CRLB (the benchmark checks 5 %)."""
    rng = np.random.default_rng(13)
    p = cluster(rng, 6)
    d0, q0 = exact_ranges(BOX, p)
    sq, bound = [], network_crlb(BOX, p, np.full(d0.shape, 0.1), np.full(q0.shape, 0.1))
    for _ in range(150):
        d = d0 + rng.normal(0, 0.1, d0.shape)
        q = q0 + rng.normal(0, 0.1, q0.shape)
        q = np.triu(q, 1)
        q[q == 0] = np.nan
        fix = solve_cluster(BOX, d, q, x0=p, covariance="none")
        sq.append(np.sum((fix.positions - p) ** 2, axis=1))
    rmse = np.sqrt(np.mean(sq))
    crlb = np.sqrt(np.mean(np.trace(bound.covariance, axis1=1, axis2=2)))
    assert abs(rmse / crlb - 1.0) < 0.10


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"anchors": np.zeros((4, 2))}, GeometryError, "anchors have shape"),
        ({"ranges": np.zeros((3, 5))}, GeometryError, "ranges have shape"),
        ({"inter_ranges": np.zeros((2, 2))}, GeometryError, "inter_ranges have shape"),
        ({"x0": np.zeros((2, 3))}, GeometryError, "x0 has shape"),
        ({"loss": "bisquare"}, ConfigError, "unknown loss 'bisquare'"),
        ({"covariance": "full"}, ConfigError, "covariance mode"),
        ({"linear_solver": "qr"}, ConfigError, "linear solver"),
        ({"sigma": np.ones((2, 2))}, GeometryError, "sigma has shape"),
        ({"max_iter": -1}, ConfigError, "max_iter"),
    ],
)
def test_bad_inputs_raise(kwargs: dict[str, object], error: type[Exception], match: str) -> None:
    rng = np.random.default_rng(0)
    p = cluster(rng, 3)
    d, q = exact_ranges(BOX, p)
    args: dict[str, object] = {"anchors": BOX, "ranges": d, "inter_ranges": q, "x0": p}
    args.update(kwargs)
    with pytest.raises(error, match=match):
        solve_cluster(**args)  # type: ignore[arg-type]


def test_bad_edges_raise() -> None:
    d = np.ones((3, 8))
    with pytest.raises(GeometryError, match="edges must join"):
        links_from_edges(BOX, d, np.array([[0, 3]]), np.array([1.0]))
    with pytest.raises(GeometryError, match="edges must join"):
        links_from_edges(BOX, d, np.array([[1, 1]]), np.array([1.0]))
    with pytest.raises(GeometryError, match="edge_ranges"):
        links_from_edges(BOX, d, np.array([[0, 1]]), np.array([1.0, 2.0]))


@pytest.mark.parametrize("covariance", ["exact", "block"])
def test_dense_small_cluster_path_equals_sparse(monkeypatch: pytest.MonkeyPatch, covariance: str) -> None:
    import uwbswarm.coop.joint as joint

    rng = np.random.default_rng(13)
    p = cluster(rng, 6)
    d, q = exact_ranges(BOX, p)
    d = d + rng.normal(0, 0.1, d.shape)
    d[:, 3:] = np.nan  # three anchors each: the inter-UAV ranges make them observable
    q = np.triu(q + rng.normal(0, 0.1, q.shape), 1)
    q[q == 0] = np.nan
    x0 = p + rng.normal(0, 0.3, p.shape)
    dense = solve_cluster(BOX, d, q, x0=x0, covariance=covariance)
    monkeypatch.setattr(joint, "_DENSE_MAX_UNKNOWNS", 0)
    sparse = solve_cluster(BOX, d, q, x0=x0, covariance=covariance)
    np.testing.assert_allclose(dense.positions, sparse.positions, atol=1e-9)
    np.testing.assert_allclose(dense.covariance, sparse.covariance, rtol=1e-7, atol=1e-12)
    assert dense.iterations == sparse.iterations and dense.converged == sparse.converged


def test_small_cluster_components_equal_scipy() -> None:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from uwbswarm.coop.links import _components

    rng = np.random.default_rng(14)
    for _ in range(50):
        k = int(rng.integers(1, 40))
        n_edges = int(rng.integers(0, 2 * k))
        i, j = rng.integers(0, k, n_edges), rng.integers(0, k, n_edges)
        n, label = _components(k, i, j)
        n_ref, ref = connected_components(
            coo_matrix((np.ones(n_edges), (i, j)), shape=(k, k)), directed=False
        )
        assert n == n_ref
        # Same partition: labels map one-to-one.
        pairs = set(zip(label.tolist(), ref.tolist(), strict=True))
        assert len(pairs) == n


#: Four nodes on a lab floor (the TIERS case-4 layout, m) and four tags on the same floor beyond them.
FLOOR_ANCHORS = np.array([[0.4, -0.36, 0.16], [3.36, -0.39, 0.12], [0.62, 2.2, 0.12], [3.8, 3.44, 0.09]])
FLOOR_TAGS = np.array([[0.62, 4.95, 0.07], [6.02, 5.66, 0.06], [5.18, 0.53, 0.19], [0.9, 5.2, 0.3]])


def _noisy(
    rng: np.random.Generator, d: np.ndarray, q: np.ndarray, sigma: float
) -> tuple[np.ndarray, np.ndarray]:
    """Anchor and inter-UAV ranges with N(0, sigma²) noise, each UAV pair once (upper triangle, NaN below)."""
    d = d + rng.normal(0.0, sigma, d.shape)
    q = np.triu(q + rng.normal(0.0, sigma, q.shape), 1)
    q[q == 0] = np.nan
    return d, q


def _floor_ranges(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Ranges of the floor scene read 0.25 m long, with a steady 0.08 m per link against a noise scale
    of 0.02 m: large residuals, which Gauss-Newton alone converges on only linearly."""
    d, q = exact_ranges(FLOOR_ANCHORS, FLOOR_TAGS)
    d = d + 0.25 + rng.normal(0.0, 0.08, d.shape)
    q = np.triu(q + 0.25 + rng.normal(0.0, 0.08, q.shape), 1)
    q[q == 0] = np.nan
    return d, q


def test_large_residuals_near_the_anchors_plane_converge() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        d, q = _floor_ranges(rng)
        x0 = FLOOR_TAGS + np.array([0.0, 0.0, 1.0])
        fix = solve_cluster(FLOOR_ANCHORS, d, q, x0=x0, sigma=0.02)
        # Gauss-Newton alone left 4 of these 20 NOT_CONVERGED after 30 iterations. (The 0.08 m per link
        # fails the residual test at 0.02 m: INCONSISTENT, as it should.)
        assert fix.converged and fix.iterations <= 15
        assert np.all(fix.status != ClusterStatus.NOT_CONVERGED)
        tight = solve_cluster(FLOOR_ANCHORS, d, q, x0=x0, sigma=0.02, max_iter=500, tol=1e-12)
        np.testing.assert_allclose(fix.positions, tight.positions, atol=1e-6)


def test_known_heights_without_inter_ranges_are_two_d_fixes() -> None:
    from uwbswarm.solvers import solve

    rng = np.random.default_rng(4)
    p = cluster(rng, 5)
    d, _q = exact_ranges(BOX, p)
    d = d + rng.normal(0.0, 0.1, d.shape)
    fix = solve_cluster(BOX, d, None, x0=p + rng.normal(0.0, 0.3, p.shape), heights=p[:, 2], tol=1e-12)
    np.testing.assert_array_equal(fix.positions[:, 2], p[:, 2])
    for k in range(len(p)):
        two_d = solve(BOX, d[k], method="gn", sigma=0.1, height=float(p[k, 2]))
        np.testing.assert_allclose(fix.positions[k], two_d.positions, atol=1e-7)
        np.testing.assert_allclose(fix.covariance[k], two_d.covariance, rtol=1e-6, atol=1e-10)


def test_known_heights_join_the_cluster() -> None:
    rng = np.random.default_rng(5)
    p = cluster(rng, 6)
    d, q = exact_ranges(BOX, p)
    d[:, 3:] = np.nan  # three anchors each, the same three: the inter-UAV ranges tie the cluster
    heights = p[:, 2].copy()
    heights[0] = np.nan  # one UAV's height left free
    fix = solve_cluster(BOX, d, q, x0=p + rng.normal(0.0, 0.3, p.shape), heights=heights)
    assert fix.converged and np.all(fix.status == ClusterStatus.OK)
    np.testing.assert_allclose(fix.positions, p, atol=ATOL_M)
    np.testing.assert_array_equal(fix.positions[1:, 2], p[1:, 2])
    assert np.all(fix.covariance[1:, 2, :] == 0.0) and np.all(fix.covariance[1:, :, 2] == 0.0)
    assert fix.covariance[0, 2, 2] > 0.0
    with pytest.raises(GeometryError, match="heights has shape"):
        solve_cluster(BOX, d, q, x0=p, heights=heights[:3])


def test_a_uav_whose_ranges_do_not_fit_is_inconsistent() -> None:
    rng = np.random.default_rng(6)
    p = cluster(rng, 6)
    d, q = _noisy(rng, *exact_ranges(BOX, p), 0.1)
    x0 = p + rng.normal(0.0, 0.3, p.shape)
    assert np.all(solve_cluster(BOX, d, q, x0=x0).status == ClusterStatus.OK)
    d[2, :4] += 0.6  # four of UAV 2's eight ranges read long (NLOS): no position fits them
    fix = solve_cluster(BOX, d, q, x0=x0)
    assert fix.status[2] == ClusterStatus.INCONSISTENT
    assert np.sum(fix.status == ClusterStatus.OK) >= 4
    # Known heights leave each UAV one more degree of freedom; ranges that fit still pass.
    d[2, :4] -= 0.6
    held = solve_cluster(BOX, d, q, x0=x0, heights=p[:, 2])
    assert np.all(held.status == ClusterStatus.OK)


def test_known_heights_hold_from_coincident_starts() -> None:
    rng = np.random.default_rng(7)
    p = cluster(rng, 3)
    p[:, 2] = 3.0
    d, q = exact_ranges(BOX, p)
    fix = solve_cluster(BOX, d, q, x0=np.full((3, 3), np.nan), heights=3.0)  # all start at the anchors' mean
    np.testing.assert_array_equal(fix.positions[:, 2], 3.0)
    np.testing.assert_allclose(fix.positions, p, atol=ATOL_M)
    with pytest.raises(GeometryError, match="heights hold inf"):
        solve_cluster(BOX, d, q, x0=p, heights=[3.0, np.inf, 3.0])


def test_curvature_is_the_rest_of_the_costs_hessian() -> None:
    """Gauss-Newton's H plus :meth:`NormalEquations.curvature` is the Hessian of 0.5 sum u² (finite
    differences of the gradient)."""
    rng = np.random.default_rng(8)
    p = cluster(rng, 4)
    d, q = _noisy(rng, *exact_ranges(BOX, p), 0.3)
    links = build_links(BOX, d, q, sigma=0.1)
    ne = NormalEquations.from_links(links)

    def grad(x: np.ndarray) -> np.ndarray:
        u, ga, gi = ne.gradients(x)
        return ne.assemble(u, ga, gi, np.ones_like(u))[1]

    u, ga, gi = ne.gradients(p)
    w = np.ones_like(u)
    full = ne.dense(ne.assemble(u, ga, gi, w)[0] + ne.curvature(p, u, w))
    step = 1e-6
    numeric = np.empty_like(full)
    for i in range(full.shape[0]):
        e = np.zeros(full.shape[0])
        e[i] = step
        numeric[:, i] = (grad(p + e.reshape(p.shape)) - grad(p - e.reshape(p.shape))) / (2 * step)
    np.testing.assert_allclose(full, numeric, rtol=1e-5, atol=1e-3)


def test_positive_definite_dense_and_sparse_agree() -> None:
    from uwbswarm.coop._linalg import positive_definite

    swap = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # indefinite, zero first pivot
    rng = np.random.default_rng(9)
    a = rng.normal(size=(6, 6))
    cases = [(swap, False), (a @ a.T + 0.1 * np.eye(6), True), (a + a.T, False)]
    for h, want in cases:
        zero = np.zeros(len(h))
        assert positive_definite(h, zero) is want
        assert positive_definite(sp.bsr_matrix(h, blocksize=(3, 3)), zero) is want
