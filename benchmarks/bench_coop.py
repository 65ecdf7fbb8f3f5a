"""Joint cluster solver: accuracy against the network CRLB, the 3-anchor formation, and scale.

Run: ``.venv/bin/python benchmarks/bench_coop.py [--quick]``. Every figure is printed next to its target
(issue 5); seeded, so every run prints the same accuracy figures (timings vary with the machine's load).

1. LOS: 10 UAVs in an 8-anchor box, all anchor and inter-UAV ranges, sigma 0.1 m; Monte Carlo RMS error of
   the joint solver vs the network CRLB (target: within 5 %).
2. Formation: 10 UAVs on a 3 m ring at 3 m / 5 m alternating heights, each hearing only 3 anchors (its
   nearest, 4th and 7th nearest); per-UAV error with and without inter-UAV ranges next to both CRLBs
   (authors' metric sqrt(|e|^2 / 3), target: bound about 0.22 m -> 0.09 m, the solver following it).
3. Scale: K UAVs with about 10 neighbours each and 8 anchors, a moving swarm, 3 LM iterations warm-started
   from the previous epoch; time per epoch (target <= 50 ms at 1,000 UAVs) against a dense-normal-matrix
   Gauss-Newton baseline timed in the same run; then the growth with K (100 ... 20,000) in a scene where
   each UAV ranges to its 8 nearest anchors of a grid (see ``_swarm``).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.spatial import cKDTree

from uwbswarm.coop import links_from_edges, solve_cluster, solve_cluster_links
from uwbswarm.geometry import network_crlb

SIGMA = 0.1
BOX = np.array(
    [[0, 0, 0], [20, 0, 0], [20, 20, 0], [0, 20, 0], [0, 0, 8], [20, 0, 8], [20, 20, 8], [0, 20, 8]],
    dtype=np.float64,
)


def _noisy(p: np.ndarray, rng: np.random.Generator, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = np.linalg.norm(p[:, None] - BOX[None], axis=2) + rng.normal(0, SIGMA, (p.shape[0], 8))
    d[~mask] = np.nan
    q = np.linalg.norm(p[:, None] - p[None], axis=2) + rng.normal(0, SIGMA, (p.shape[0],) * 2)
    q = np.triu(q, 1)
    q[q == 0] = np.nan
    return d, q


def los(trials: int) -> None:
    rng = np.random.default_rng(2024)
    k = 10
    p = rng.uniform([3, 3, 1.5], [17, 17, 6.5], (k, 3))
    full = np.ones((k, 8), dtype=bool)
    bound = network_crlb(BOX, p, np.full((k, 8), SIGMA), np.full((k, k), SIGMA))
    sq = []
    for _ in range(trials):
        d, q = _noisy(p, rng, full)
        fix = solve_cluster(BOX, d, q, x0=p + rng.normal(0, 0.3, p.shape), covariance="none")
        sq.append(np.sum((fix.positions - p) ** 2, axis=1))
    rmse = float(np.sqrt(np.mean(sq)))
    crlb = float(np.sqrt(np.mean(bound.peb**2)))
    print(f"[LOS] {k} UAVs, 8 anchors + all inter-UAV ranges, sigma {SIGMA} m, {trials} runs")
    print(f"  3-D RMSE {rmse:.4f} m   network CRLB {crlb:.4f} m   ratio {rmse / crlb:.3f}   target <= 1.05")


def formation_scene() -> tuple[np.ndarray, np.ndarray]:
    """Positions (10, 3) and the 3-anchor visibility mask (10, 8) of the formation scenario."""
    k = 10
    ang = np.arange(k) * 2 * np.pi / k
    p = np.column_stack([10 + 3 * np.cos(ang), 10 + 3 * np.sin(ang), 4.0 + (np.arange(k) % 2 - 0.5) * 2.0])
    order = np.argsort(np.linalg.norm(p[:, None] - BOX[None], axis=2), axis=1)
    mask = np.zeros((k, 8), dtype=bool)
    for u in range(k):
        mask[u, order[u, [0, 3, 6]]] = True
    return p, mask


def formation(trials: int) -> None:
    rng = np.random.default_rng(7)
    p, mask = formation_scene()
    k = p.shape[0]
    sa = np.where(mask, SIGMA, np.nan)
    b_alone = network_crlb(BOX, p, sa, None).rmse_bound
    b_coop = network_crlb(BOX, p, sa, np.full((k, k), SIGMA)).rmse_bound
    e_alone, e_coop = [], []
    for _ in range(trials):
        d, q = _noisy(p, rng, mask)
        x0 = p + rng.normal(0, 0.3, p.shape)
        e_alone.append(np.sum((solve_cluster(BOX, d, None, x0=x0, covariance="none").positions - p) ** 2, 1))
        e_coop.append(np.sum((solve_cluster(BOX, d, q, x0=x0, covariance="none").positions - p) ** 2, 1))
    r_alone = np.sqrt(np.mean(e_alone, axis=0) / 3)
    r_coop = np.sqrt(np.mean(e_coop, axis=0) / 3)
    print(f"[formation] 10 UAVs, 3 anchors each, sigma {SIGMA} m, {trials} runs; metric sqrt(|e|^2/3)")
    print("  UAV   alone: RMSE   CRLB  | with inter-UAV: RMSE   CRLB")
    for u in range(k):
        print(
            f"  {u:3d}        {r_alone[u]:.3f}  {b_alone[u]:.3f}  |"
            f"              {r_coop[u]:.3f}  {b_coop[u]:.3f}"
        )
    ra, rc = float(np.sqrt(np.mean(r_alone**2))), float(np.sqrt(np.mean(r_coop**2)))
    ba, bc = float(np.sqrt(np.mean(b_alone**2))), float(np.sqrt(np.mean(b_coop**2)))
    print(f"  all        {ra:.3f}  {ba:.3f}  |              {rc:.3f}  {bc:.3f}")
    print(
        f"  bound {ba:.3f} -> {bc:.3f} m (target about 0.22 -> 0.09); solver {ra:.3f} -> {rc:.3f} m "
        f"(ratio to bound {ra / ba:.2f} / {rc / bc:.2f})"
    )


def _swarm(k: int, rng: np.random.Generator, tiled: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Anchors, positions (K, 3) and inter-UAV edges (about 10 neighbours) of a swarm 3 m apart.

    ``tiled=False``: the 8 anchors at the corners of the area (0 and 30 m high), as in the issue's 1,000-UAV
    case; the area grows with K so interior UAVs see ever more distant anchors. ``tiled=True``: anchors on a
    30 m grid at 0 and 30 m, each UAV ranging to its 8 nearest (what a large deployment with a ~100 m UWB
    range looks like); the per-UAV geometry then does not degrade with K.
    """
    side = np.sqrt(k) * 3.0
    if tiled:
        g = np.arange(0.0, side + 30.0, 30.0)
        gx, gy, gz = np.meshgrid(g, g, [0.0, 30.0], indexing="ij")
        anchors = np.column_stack([gx.ravel(), gy.ravel(), gz.ravel()])
    else:
        anchors = np.array(
            [
                [0, 0, 0],
                [side, 0, 0],
                [side, side, 0],
                [0, side, 0],
                [0, 0, 30],
                [side, 0, 30],
                [side, side, 30],
                [0, side, 30],
            ],
            dtype=np.float64,
        )
    p = np.column_stack([rng.uniform(0, side, (k, 2)), rng.uniform(5, 25, k)])
    tree = cKDTree(p)
    dist, _ = tree.query(p, 11)
    edges = tree.query_pairs(float(np.median(dist[:, 10])), output_type="ndarray")
    return anchors, p, edges


def _anchor_ranges(
    anchors: np.ndarray, p: np.ndarray, nearest: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """(K, M) noisy ranges to each UAV's ``nearest`` anchors (K, 8), NaN elsewhere."""
    d = np.full((p.shape[0], anchors.shape[0]), np.nan)
    rows = np.arange(p.shape[0])[:, None]
    d[rows, nearest] = np.linalg.norm(p[:, None] - anchors[nearest], axis=2) + rng.normal(
        0, SIGMA, nearest.shape
    )
    return d


def _dense_gauss_newton(
    anchors: np.ndarray, d: np.ndarray, edges: np.ndarray, z: np.ndarray, x0: np.ndarray, iters: int
) -> np.ndarray:
    """Baseline: the same Gauss-Newton with a dense (3K, 3K) normal matrix and numpy.linalg.solve."""
    x = x0.copy()
    k = x.shape[0]
    for _ in range(iters):
        h = np.zeros((3 * k, 3 * k))
        g = np.zeros(3 * k)
        da = x[:, None] - anchors[None]
        na = np.linalg.norm(da, axis=2)
        ua = np.nan_to_num(da / na[..., None] * np.isfinite(d)[..., None])
        ra = np.nan_to_num(na - d)
        for m in range(anchors.shape[0]):
            for a in range(3):
                g[a::3] += ua[:, m, a] * ra[:, m]
        blk = np.einsum("kmi,kmj->kij", ua, ua)
        for i in range(k):
            h[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] += blk[i]
        di = x[edges[:, 0]] - x[edges[:, 1]]
        ni = np.linalg.norm(di, axis=1)
        ui = di / ni[:, None]
        ri = ni - z
        for e, (i, j) in enumerate(edges):
            o = np.outer(ui[e], ui[e])
            h[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] += o
            h[3 * j : 3 * j + 3, 3 * j : 3 * j + 3] += o
            h[3 * i : 3 * i + 3, 3 * j : 3 * j + 3] -= o
            h[3 * j : 3 * j + 3, 3 * i : 3 * i + 3] -= o
            g[3 * i : 3 * i + 3] += ui[e] * ri[e]
            g[3 * j : 3 * j + 3] -= ui[e] * ri[e]
        x = x - np.linalg.solve(h, g).reshape(k, 3)
    return x


def scale(sizes: tuple[int, ...], epochs: int, tiled: bool) -> None:
    scene = (
        "each UAV ranges its 8 nearest anchors of a 30 m grid" if tiled else "8 anchors at the area's corners"
    )
    print(f"[scale] ~10 neighbours, {scene}; 3 LM iterations warm-started from the previous epoch")
    print("      K  neighbours   ms/epoch  RMSE (m)   baseline dense GN ms/epoch  speed-up")
    for k in sizes:
        rng = np.random.default_rng(k)
        anchors, p, edges = _swarm(k, rng, tiled)
        vel = rng.normal(0, 1.0, (k, 3)) * 0.02  # 1 m/s at 50 Hz
        est = p + rng.normal(0, 0.1, p.shape)
        times, sq = [], []
        for _t in range(epochs):
            p = p + vel
            nearest = np.argsort(np.linalg.norm(p[:, None] - anchors[None], axis=2), axis=1)[:, :8]
            d = _anchor_ranges(anchors, p, nearest, rng)
            z = np.linalg.norm(p[edges[:, 0]] - p[edges[:, 1]], axis=1) + rng.normal(0, SIGMA, len(edges))
            t0 = time.perf_counter()
            links = links_from_edges(anchors, d, edges, z, sigma=SIGMA, sigma_inter=SIGMA)
            fix = solve_cluster_links(links, x0=est, max_iter=3, covariance="block")
            times.append(time.perf_counter() - t0)
            est = fix.positions
            sq.append(np.mean(np.sum((est - p) ** 2, axis=1)))
        ms = 1e3 * float(np.median(times))
        base = ""
        if k <= 1000 and not tiled:
            t0 = time.perf_counter()
            _dense_gauss_newton(anchors, d, edges, z, est, 1)
            tb = 3e3 * (time.perf_counter() - t0)  # one iteration timed, times 3
            base = f"{tb:10.1f}                  {tb / ms:6.1f}x"
        target = "   (target <= 50 ms)" if k == 1000 else ""
        print(
            f"  {k:5d}  {2 * len(edges) / k:10.1f}  {ms:9.1f}  {np.sqrt(np.mean(sq)):8.3f}   {base}{target}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer Monte Carlo runs, no 20,000-UAV case")
    args = parser.parse_args()
    los(200 if args.quick else 1000)
    formation(200 if args.quick else 1000)
    scale((100, 1000), 5 if args.quick else 10, tiled=False)
    scale((100, 1000, 5000) if args.quick else (100, 1000, 5000, 20000), 5, tiled=True)


if __name__ == "__main__":
    main()
