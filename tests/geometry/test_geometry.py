"""Tests of uwbswarm.geometry: small linear algebra, Fisher information, CRLB, DOP, network bounds, frames."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uwbswarm.errors import GeometryError
from uwbswarm.geometry import (
    anchor_frame,
    central_difference_jacobian,
    cond_sym,
    crlb,
    dop,
    eigvals_sym,
    enu2geodetic,
    fisher_information,
    geodetic2enu,
    inv_sym,
    is_coplanar,
    network_crlb,
    network_fisher_information,
    range_sigma,
)

RTOL = 1e-9
ATOL_M = 1e-6
JAC_ATOL = 1e-6

BOX = np.array(
    [[0, 0, 0], [18, 0, 0], [18, 12, 0], [0, 12, 0], [0, 0, 7.9], [18, 0, 7.9], [18, 12, 7.9], [0, 12, 7.9]],
    dtype=float,
)


def _spd(rng: np.random.Generator, n: int, d: int) -> np.ndarray:
    a = rng.normal(size=(n, d, d))
    return a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(d)


@pytest.mark.parametrize("d", [1, 2, 3])
def test_small_linalg_matches_numpy(d: int) -> None:
    rng = np.random.default_rng(1)
    a = _spd(rng, 500, d)
    inv, det = inv_sym(a)
    np.testing.assert_allclose(inv, np.linalg.inv(a), rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(det, np.linalg.det(a), rtol=1e-8)
    np.testing.assert_allclose(eigvals_sym(a), np.linalg.eigvalsh(a), rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(cond_sym(a), np.linalg.cond(a), rtol=1e-6)


def test_singular_matrix_gives_nan_inverse_and_inf_condition() -> None:
    a = np.zeros((2, 3, 3))
    a[0] = np.diag([1.0, 1.0, 0.0])
    inv, det = inv_sym(a)
    assert np.isnan(inv).all() and (det == 0).all()
    assert np.isinf(cond_sym(a)).all()


def test_fisher_information_matches_definition() -> None:
    rng = np.random.default_rng(2)
    p = rng.uniform([0, 0, 0], [18, 12, 7.9], (50, 3))
    sig = rng.uniform(0.05, 0.3, (50, 8))
    info = fisher_information(BOX, p, sig)
    u = (p[:, None] - BOX) / np.linalg.norm(p[:, None] - BOX, axis=2, keepdims=True)
    ref = np.einsum("nm,nmi,nmj->nij", 1 / sig**2, u, u)
    np.testing.assert_allclose(info, ref, rtol=RTOL)


def test_crlb_figures_and_sigma_models() -> None:
    p = np.array([[9.0, 6.0, 4.0], [2.0, 3.0, 1.0]])
    res = crlb(BOX, p, 0.1)
    tr = np.trace(res.covariance, axis1=1, axis2=2)
    np.testing.assert_allclose(res.rmse_bound, np.sqrt(tr / 3), rtol=RTOL)
    np.testing.assert_allclose(res.peb, np.sqrt(tr), rtol=RTOL)
    assert (res.n_links == 8).all()
    # A constant sigma(d) model equals the scalar; the bound scales linearly with sigma.
    np.testing.assert_allclose(crlb(BOX, p, lambda d: 0.1 + 0 * d).covariance, res.covariance, rtol=RTOL)
    np.testing.assert_allclose(crlb(BOX, p, 0.2).rmse_bound, 2 * res.rmse_bound, rtol=RTOL)
    # NaN sigma removes a link; fewer links never tighten the bound.
    sig = np.full((2, 8), 0.1)
    sig[:, 0] = np.nan
    fewer = crlb(BOX, p, sig)
    assert (fewer.n_links == 7).all() and (fewer.rmse_bound >= res.rmse_bound).all()
    # Known height: 2-D bound with zero z variance, never above the 3-D one.
    flat = crlb(BOX, p, 0.1, known_height=True)
    assert (flat.covariance[:, 2, 2] == 0).all() and (flat.peb <= res.peb).all()


def test_crlb_singular_geometry_is_infinite() -> None:
    line = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], dtype=float)
    res = crlb(line, np.array([1.0, 2.0, 3.0]), 0.1)
    assert np.isinf(res.rmse_bound) and res.condition > 1e12


def test_dop_relations() -> None:
    rng = np.random.default_rng(3)
    p = rng.uniform([0, 0, 0], [18, 12, 7.9], (100, 3))
    r = dop(BOX, p)
    np.testing.assert_allclose(r.gdop, r.pdop)
    np.testing.assert_allclose(r.hdop**2 + r.vdop**2, r.pdop**2, rtol=1e-12)
    np.testing.assert_allclose(r.pdop * 0.1, crlb(BOX, p, 0.1).peb, rtol=1e-12)
    masked = dop(BOX, p, mask=np.arange(8) < 6)
    assert (masked.pdop >= r.pdop).all()


def _all_ranges(anchors: np.ndarray, flat: np.ndarray, k: int) -> np.ndarray:
    x = flat.reshape(k, 3)
    out = [np.linalg.norm(x[i] - anchors, axis=1) for i in range(k)]
    out += [np.array([np.linalg.norm(x[i] - x[j])]) for i in range(k) for j in range(i + 1, k)]
    return np.concatenate(out)


def test_network_fisher_information_equals_jacobian_form() -> None:
    rng = np.random.default_rng(4)
    k = 4
    pos = rng.uniform([1, 1, 1], [17, 11, 7], (k, 3))
    sa = rng.uniform(0.05, 0.3, (k, 8))
    si = rng.uniform(0.05, 0.3, (k, k))
    si = np.triu(si, 1) + np.triu(si, 1).T
    info = network_fisher_information(BOX, pos, sa, si)
    jac = central_difference_jacobian(lambda x: _all_ranges(BOX, x, k), pos.ravel())
    sig = np.concatenate([sa.ravel(), [si[i, j] for i in range(k) for j in range(i + 1, k)]])
    ref = jac.T @ np.diag(1 / sig**2) @ jac
    np.testing.assert_allclose(info, ref, rtol=1e-6, atol=1e-6)
    nc = network_crlb(BOX, pos, sa, si)
    alone = crlb(BOX, pos, sa)
    assert (nc.rmse_bound <= alone.rmse_bound + 1e-12).all()
    # No inter-tag ranges: block diagonal, per-tag bounds equal the single-tag CRLB.
    nc0 = network_crlb(BOX, pos, sa, None)
    np.testing.assert_allclose(nc0.covariance, alone.covariance, rtol=1e-9)
    # Batched leading axes.
    nb = network_crlb(BOX, np.stack([pos, pos]), np.stack([sa, sa]), np.stack([si, si]))
    np.testing.assert_allclose(nb.rmse_bound[1], nc.rmse_bound, rtol=1e-12)


def test_network_missing_links_and_anchorless_tag() -> None:
    pos = np.array([[5.0, 5.0, 3.0], [9.0, 6.0, 4.0]])
    sa = np.full((2, 8), 0.1)
    sa[1] = np.nan  # tag 2 has no anchor ranges: only one inter-tag range, unobservable
    si = np.array([[np.nan, 0.1], [0.1, np.nan]])
    res = network_crlb(BOX, pos, sa, si)
    assert np.isinf(res.rmse_bound).all()


def test_anchor_frame_and_coplanarity() -> None:
    assert not is_coplanar(BOX)
    assert is_coplanar(BOX[:4])
    fr = anchor_frame(BOX, np.array([[True] * 8, [True] * 4 + [False] * 4, [True, True] + [False] * 6]))
    assert fr.rank.tolist() == [3, 2, 1]
    np.testing.assert_allclose(fr.axes[1, -1], [0, 0, 1], atol=1e-12)  # normal of the floor, pointing up
    np.testing.assert_allclose(np.linalg.det(fr.axes), 1.0)


@given(st.floats(-80, 80), st.floats(-179, 179), st.floats(-100, 2000))
@settings(deadline=None, max_examples=50)
def test_frames_round_trip(lat: float, lon: float, h: float) -> None:
    origin = np.array([lat, lon, h])
    enu = np.array([[10.0, -20.0, 3.0], [0.0, 0.0, 0.0], [1500.0, 800.0, -40.0]])
    back = geodetic2enu(enu2geodetic(enu, origin), origin)
    np.testing.assert_allclose(back, enu, atol=1e-6)


def test_frames_known_values_and_errors() -> None:
    origin = [45.0, 7.0, 100.0]
    np.testing.assert_allclose(geodetic2enu(np.array([origin]), origin), [[0, 0, 0]], atol=1e-9)
    up = enu2geodetic(np.array([0.0, 0.0, 10.0]), origin)
    np.testing.assert_allclose(up, [45.0, 7.0, 110.0], atol=1e-9)
    with pytest.raises(GeometryError, match="latitude"):
        geodetic2enu(np.zeros(3), [95.0, 0.0, 0.0])
    with pytest.raises(GeometryError, match="expected"):
        enu2geodetic(np.zeros(2), origin)


def test_central_difference_jacobian() -> None:
    def f(x: np.ndarray) -> np.ndarray:
        return np.stack([np.sin(x[..., 0]) * x[..., 1], x[..., 0] ** 2 + np.exp(x[..., 1])], -1)

    x = np.array([[0.3, 1.2], [1.0, -0.5]])
    j = central_difference_jacobian(f, x)
    ref = np.array([[[np.cos(x0) * x1, np.sin(x0)], [2 * x0, np.exp(x1)]] for x0, x1 in x])
    np.testing.assert_allclose(j, ref, atol=JAC_ATOL)
    with pytest.raises(GeometryError, match="step"):
        central_difference_jacobian(f, x, step=0.0)


def test_bad_inputs_raise() -> None:
    with pytest.raises(GeometryError, match=r"\(M, 3\)"):
        crlb(np.zeros((4, 2)), np.zeros(3))
    with pytest.raises(GeometryError, match="points"):
        fisher_information(BOX, np.zeros(2))
    with pytest.raises(GeometryError, match="positive"):
        range_sigma(-1.0, np.ones(3))
    with pytest.raises(GeometryError, match="broadcastable"):
        crlb(BOX, np.zeros((2, 3)), np.ones((3, 8)))
