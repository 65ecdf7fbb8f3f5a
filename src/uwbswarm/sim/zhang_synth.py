"""Synthetic Zhang et al. 2025 campaigns: flights, static ranging tests, the dataset in the authors' layout.

:func:`simulate_zhang_campaign` reproduces the whole measurement campaign with known truth:

- four flights (straight and climb outdoors, circle and disperse indoors), 7 UAVs x 30 points, channels 2..5;
  the UAVs do not sit on their planned points: each (point, UAV) is displaced by a bias plus Gaussian
  deviation fitted from the real flights (:data:`PLAN_DEVIATION`, :func:`fit_plan_deviation`), the same for
  all channels, plus a small per-channel hover jitter (``hover_sigma_m``; the channels were captured about
  10.8 s apart); the anchor ranges come from the fitted error
  model of that environment and channel (:func:`~uwbswarm.ranging.zhang.zhang_error_model`: bias trend,
  distance-dependent noise, per-link offsets, NLOS excess, stale repeats along the points, 1 cm steps);
- measured UAV-UAV ranges (which the real dataset lacks): the same channel's LOS model on the true pairwise
  distances, symmetric, with a small NLOS share and no stale repeats;
- the authors' fixes: their anchor-referenced linear least squares
  (:func:`uwbswarm.solvers.linear.solve_anchor_ref_lls`, zero ranges dropped);
- the static ranging tests: 7 distances x LOS/NLOS x 4 channels x captures of 50 Hz ANCHOR_FRAME0 streams
  (only block 0 valid, ``local_time`` advancing 20 ms), cut at a random byte like a serial read.

:func:`write_synthetic_dataset` writes it with :func:`uwbswarm.io.write_dataset` (so it passes
``uwbswarm dataset check``), plus ``Synthetic_truth/`` with the true positions and the measured UAV-UAV ranges
as tidy CSV tables (columns ``epoch`` = point, ``tag_id`` = UAV, ``channel``, ...).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pandas as pd

from uwbswarm.arrays import BoolArray, FloatArray
from uwbswarm.io import (
    STATIC_TRUE_M,
    Environment,
    Flight,
    InterRangeTable,
    PointChannel,
    Propagation,
    Site,
    StaticCapture,
    TruthTable,
    ZhangDataset,
    write_dataset,
)
from uwbswarm.io.outputs import check_folder_output, write_folder
from uwbswarm.protocol.linktrack import AnchorFrame0
from uwbswarm.ranging.zhang import (
    FLIGHT_NLOS_PROBABILITY,
    FLIGHT_STALE_PROBABILITY,
    ZHANG_CHANNELS,
    ZhangEnvironment,
    zhang_error_model,
)
from uwbswarm.sim.scenes import ZhangFlight, planned_flight, zhang_scene
from uwbswarm.solvers.linear import solve_anchor_ref_lls

__all__ = [
    "PLAN_DEVIATION",
    "PlanDeviation",
    "StaticTest",
    "SyntheticDataset",
    "SyntheticFlight",
    "ZhangCampaign",
    "campaign_to_dataset",
    "fit_plan_deviation",
    "simulate_zhang_campaign",
    "write_synthetic_dataset",
]

_FRAME_LEN = 896
_DIS0_AT = 13  # block 0 dis0, uint16 LE (cm)
_LOCAL_TIME_AT = 879  # u32 LE (ms)
_SYSTEM_TIME_AT = 889  # u32 LE (ms)
_CAPTURE_BYTES = 81920
_POINT_GAP_S = 10.8
_INTER_NLOS_PROBABILITY = 0.03
_SITE = {ZhangEnvironment.OUTDOOR: Site.OUTDOOR, ZhangEnvironment.INDOOR: Site.INDOOR}


@dataclass(frozen=True, slots=True)
class PlanDeviation:
    """Where the UAVs really were relative to the plan: ``planned + bias + N(0, diag(sigma^2))``.

    Attributes
    ----------
    bias_m : (3,) tuple, m
    sigma_m : (3,) tuple, m
    """

    bias_m: tuple[float, float, float]
    sigma_m: tuple[float, float, float]


#: Fitted by :func:`fit_plan_deviation` on the shared copy's outdoor flights (``benchmarks/
#: bench_error_model_fit.py`` prints it): robust fixes from all 32 ranges of a point (8 anchors x 4 channels)
#: sit below the plan by 0.6-1.0 m with 0.35 m horizontal spread. The indoor flights' measurements are not in
#: the shared copy; they use the mean of the outdoor ones.
PLAN_DEVIATION: dict[ZhangFlight, PlanDeviation] = {
    ZhangFlight.STRAIGHT: PlanDeviation((-0.10, 0.10, -0.56), (0.34, 0.34, 0.45)),
    ZhangFlight.CLIMB: PlanDeviation((0.01, 0.06, -1.02), (0.35, 0.31, 0.90)),
    ZhangFlight.CIRCLE: PlanDeviation((-0.05, 0.08, -0.79), (0.35, 0.33, 0.68)),
    ZhangFlight.DISPERSE: PlanDeviation((-0.05, 0.08, -0.79), (0.35, 0.33, 0.68)),
}


def fit_plan_deviation(
    anchors_m: npt.ArrayLike, planned_m: npt.ArrayLike, ranges_m: Sequence[npt.ArrayLike]
) -> PlanDeviation:
    """Fit a :class:`PlanDeviation` from a real flight.

    Each (point, UAV) is fixed from the ranges of every channel together with the robust solver
    (:func:`uwbswarm.solvers.solve`, ``method="robust"``: IRLS with fault exclusion, so NLOS and stale
    ranges are down-weighted); the bias is the per-axis median of fix minus plan and the sigma the per-axis
    normal-scaled MAD.

    Parameters
    ----------
    anchors_m : (M, 3) float, m
    planned_m : (P, K, 3) float, m
    ranges_m : sequence of (P, K, M) float arrays, m
        One per channel.
    """
    from scipy import stats as sps

    from uwbswarm.solvers import solve

    a = np.asarray(anchors_m, dtype=np.float64)
    r = np.concatenate([np.asarray(x, dtype=np.float64) for x in ranges_m], axis=-1)
    fixes = solve(np.tile(a, (len(ranges_m), 1)), r, method="robust").positions
    dev = (fixes - np.asarray(planned_m, dtype=np.float64)).reshape(-1, 3)
    dev = dev[np.isfinite(dev).all(axis=1)]
    bias = np.median(dev, axis=0)
    sigma = sps.median_abs_deviation(dev, axis=0, scale="normal")
    return PlanDeviation(
        (float(bias[0]), float(bias[1]), float(bias[2])), (float(sigma[0]), float(sigma[1]), float(sigma[2]))
    )


@dataclass(frozen=True, slots=True)
class SyntheticFlight:
    """One simulated flight, per channel.

    Attributes
    ----------
    flight : ZhangFlight
    planned_m : (P, K, 3) float64, m
    truth_m : mapping channel -> (P, K, 3) float64, m
        Where each UAV really was when that channel was measured.
    ranges_m : mapping channel -> (P, K, M) float64, m
        Measured anchor ranges (NaN = none), 1 cm steps.
    nlos : mapping channel -> (P, K, M) bool
        Which anchor links were NLOS.
    fixes_m : mapping channel -> (P, K, 3) float64, m
        The authors' anchor-referenced LLS fixes of ``ranges_m``.
    inter_m : mapping channel -> (P, K, K) float64, m
        Measured UAV-UAV ranges (symmetric, NaN diagonal).
    """

    flight: ZhangFlight
    planned_m: FloatArray
    truth_m: Mapping[int, FloatArray]
    ranges_m: Mapping[int, FloatArray]
    nlos: Mapping[int, BoolArray]
    fixes_m: Mapping[int, FloatArray]
    inter_m: Mapping[int, FloatArray]

    def truth_table(self) -> TruthTable:
        """True positions: epoch (= point 1..P), tag_id (= UAV 1..K), channel, x, y, z (m)."""
        rows = []
        for c, t in sorted(self.truth_m.items()):
            p, k, _ = t.shape
            ep, tag = np.meshgrid(np.arange(1, p + 1), np.arange(1, k + 1), indexing="ij")
            xyz = t.reshape(-1, 3)
            rows.append(
                pd.DataFrame(
                    {
                        "epoch": ep.ravel(),
                        "tag_id": tag.ravel(),
                        "channel": c,
                        "x": xyz[:, 0],
                        "y": xyz[:, 1],
                        "z": xyz[:, 2],
                    }
                )
            )
        return TruthTable.from_frame(pd.concat(rows, ignore_index=True), source=f"{self.flight.folder} truth")

    def inter_table(self) -> InterRangeTable:
        """Measured UAV-UAV ranges: epoch, node_a < node_b, channel, range_m (m); missing ranges left out."""
        rows = []
        for c, r in sorted(self.inter_m.items()):
            p, k, _ = r.shape
            a, b = np.triu_indices(k, 1)
            for i in range(p):
                vals = r[i, a, b]
                keep = np.isfinite(vals)
                rows.append(
                    pd.DataFrame(
                        {
                            "epoch": i + 1,
                            "node_a": a[keep] + 1,
                            "node_b": b[keep] + 1,
                            "channel": c,
                            "range_m": vals[keep],
                        }
                    )
                )
        return InterRangeTable.from_frame(
            pd.concat(rows, ignore_index=True), source=f"{self.flight.folder} inter"
        )


@dataclass(frozen=True, slots=True)
class StaticTest:
    """One simulated static ranging capture (a ``data_hex{capture}.mat``).

    Attributes
    ----------
    environment : ZhangEnvironment
    condition : str
        ``"los"`` or ``"nlos"``.
    channel, distance, capture : int
        Channel 2..5, distance folder 1..7, file number 1..
    true_m : float, m
    ranges_m : (n,) float64, m
        Block-0 dis0 of every frame generated (some fall outside ``data`` where the capture is cut).
    data : bytes
        The raw capture.
    """

    environment: ZhangEnvironment
    condition: str
    channel: int
    distance: int
    capture: int
    true_m: float
    ranges_m: FloatArray
    data: bytes


@dataclass(frozen=True, slots=True)
class ZhangCampaign:
    """A whole synthetic campaign (:func:`simulate_zhang_campaign`)."""

    flights: tuple[SyntheticFlight, ...]
    static: tuple[StaticTest, ...]
    seed: int | None

    def flight(self, name: str | ZhangFlight) -> SyntheticFlight:
        """The flight of that name."""
        f = ZhangFlight.parse(name)
        for sf in self.flights:
            if sf.flight is f:
                return sf
        raise KeyError(
            f"campaign has no flight {f.value}; flights are {[s.flight.value for s in self.flights]}"
        )

    def static_samples(self) -> pd.DataFrame:
        """Every generated static range: environment, condition, channel, true_m, range_m (fit input)."""
        return pd.concat(
            [
                pd.DataFrame(
                    {
                        "environment": s.environment.value,
                        "condition": s.condition,
                        "channel": s.channel,
                        "true_m": s.true_m,
                        "range_m": s.ranges_m,
                    }
                )
                for s in self.static
            ],
            ignore_index=True,
        )


def _rng(seed: int | np.random.Generator | None) -> tuple[np.random.Generator, int | None]:
    if isinstance(seed, np.random.Generator):
        return seed, None
    return np.random.default_rng(seed), seed


def _inter_ranges(
    truth: FloatArray, env: ZhangEnvironment, channel: int, rng: np.random.Generator
) -> FloatArray:
    p, k, _ = truth.shape
    d = np.linalg.norm(truth[:, :, None, :] - truth[:, None, :, :], axis=-1)
    a, b = np.triu_indices(k, 1)
    model = zhang_error_model(env, channel, nlos_probability=_INTER_NLOS_PROBABILITY, stale_probability=0.0)
    meas = model.apply(d[:, a, b], rng, channel=channel)
    out = np.full((p, k, k), np.nan)
    out[:, a, b] = meas
    out[:, b, a] = meas
    return out


def _simulate_flight(
    flight: ZhangFlight,
    rng: np.random.Generator,
    channels: Sequence[int],
    hover_sigma_m: float,
    plan_deviation: bool,
    nlos_probability: float | None,
    stale_probability: float | None,
) -> SyntheticFlight:
    env = flight.environment
    scene = zhang_scene(env)
    planned = planned_flight(flight)
    truth: dict[int, FloatArray] = {}
    ranges: dict[int, FloatArray] = {}
    nlos: dict[int, BoolArray] = {}
    fixes: dict[int, FloatArray] = {}
    inter: dict[int, FloatArray] = {}
    p_nlos = FLIGHT_NLOS_PROBABILITY if nlos_probability is None else nlos_probability
    stale = FLIGHT_STALE_PROBABILITY if stale_probability is None else stale_probability
    dev = PLAN_DEVIATION[flight] if plan_deviation else PlanDeviation((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    where = planned + np.asarray(dev.bias_m) + rng.standard_normal(planned.shape) * np.asarray(dev.sigma_m)
    for c in channels:
        t = where + rng.normal(0.0, hover_sigma_m, planned.shape)
        t[..., 2] = np.maximum(t[..., 2], 0.05)
        true_r = scene.true_ranges(t)
        model = zhang_error_model(env, c, nlos_probability=0.0, stale_probability=stale)
        mask = rng.random(true_r.shape) < p_nlos
        r = model.apply(true_r, rng, channel=c, nlos=mask)
        r = np.where(r > 0, r, np.nan)  # 0 cm means "no range" on the wire
        truth[c], ranges[c], nlos[c] = t, r, mask
        fixes[c] = solve_anchor_ref_lls(scene.anchors, r).positions
        inter[c] = _inter_ranges(t, env, c, rng)
    return SyntheticFlight(flight, planned, truth, ranges, nlos, fixes, inter)


def _capture_bytes(
    ranges_cm: npt.NDArray[np.int64], t0_ms: int, rng: np.random.Generator, length: int
) -> bytes:
    """A 50 Hz ANCHOR_FRAME0 stream carrying ``ranges_cm`` in block 0's dis0, cut to ``length`` bytes.

    One template frame is encoded by :class:`~uwbswarm.protocol.linktrack.AnchorFrame0` and copied; only
    dis0, local_time and system_time differ between frames and are patched as numpy byte columns. This is
    done by hand because encoding every frame costs 0.6 ms and a full campaign has about 100,000 frames;
    ANCHOR_FRAME0 has no checksum (fixed 0xEE tail), and the tests decode every patched frame back.
    """
    dis = np.full((1, 8), np.nan)
    dis[0, 0] = 1.0
    template = np.frombuffer(
        AnchorFrame0.from_ranges(
            dis, local_time_ms=0, system_time_ms=0, voltage_v=4.72, node_role=1
        ).encode(),
        dtype=np.uint8,
    )
    n = len(ranges_cm)
    frames = np.tile(template, (n, 1))
    frames[:, _DIS0_AT : _DIS0_AT + 2] = np.asarray(ranges_cm, dtype="<u2").view(np.uint8).reshape(n, 2)
    local = (t0_ms + 20 * np.arange(n)).astype("<u4")
    frames[:, _LOCAL_TIME_AT : _LOCAL_TIME_AT + 4] = local.view(np.uint8).reshape(n, 4)
    frames[:, _SYSTEM_TIME_AT : _SYSTEM_TIME_AT + 4] = (
        (local + 1_000_000).astype("<u4").view(np.uint8).reshape(n, 4)
    )
    stream = frames.tobytes()
    start = 0 if rng.random() < 0.6 else int(rng.integers(1, _FRAME_LEN))
    return stream[start : start + length]


def _simulate_static(
    rng: np.random.Generator, captures: int, frames: int, channels: Sequence[int]
) -> list[StaticTest]:
    out: list[StaticTest] = []
    length = min(_CAPTURE_BYTES, (frames - 1) * _FRAME_LEN)
    for env in ZhangEnvironment:
        for cond in ("los", "nlos"):
            for c in channels:
                model = zhang_error_model(env, c, nlos_probability=0.0, stale_probability=0.0)
                for k, d in enumerate(STATIC_TRUE_M[_SITE[env]], start=1):
                    # One placement of the nodes per distance folder: one link offset for all its captures.
                    r = model.apply(np.full((captures * frames, 1), d), rng, channel=c, nlos=cond == "nlos")[
                        :, 0
                    ]
                    cm = np.clip(np.rint(r * 100), 0, 65535).astype(np.int64)
                    for j in range(captures):
                        part = cm[j * frames : (j + 1) * frames]
                        data = _capture_bytes(part, int(rng.integers(0, 2**31)), rng, length)
                        out.append(StaticTest(env, cond, c, k, j + 1, float(d), part / 100.0, data))
    return out


def simulate_zhang_campaign(
    seed: int | np.random.Generator | None = 0,
    *,
    quick: bool = False,
    flights: Sequence[str | ZhangFlight] | None = None,
    channels: Sequence[int] = ZHANG_CHANNELS,
    hover_sigma_m: float = 0.05,
    plan_deviation: bool = True,
    nlos_probability: float | None = None,
    stale_probability: float | None = None,
    static: bool = True,
) -> ZhangCampaign:
    """Simulate the Zhang campaign (module docstring).

    Parameters
    ----------
    seed : int or numpy.random.Generator, optional
        Everything is reproducible from it.
    quick : bool
        Static tests with 1 capture of 12 frames per folder instead of 10 captures of 92 frames (the flights
        are always complete).
    flights : sequence of flight names, optional
        Default all four.
    channels : sequence of int
    hover_sigma_m : float, m
        Per-axis hover jitter between the channels of one point.
    plan_deviation : bool
        Displace the UAVs from the plan as fitted from the real flights (:data:`PLAN_DEVIATION`); False puts
        them on the plan (up to the hover jitter).
    nlos_probability, stale_probability : float, optional
        Override the flight-level shares (defaults in :mod:`uwbswarm.ranging.zhang`).
    static : bool
        Also simulate the static ranging tests.
    """
    rng, seed_value = _rng(seed)
    names = [ZhangFlight.parse(f) for f in (flights if flights is not None else list(ZhangFlight))]
    sims = tuple(
        _simulate_flight(f, rng, channels, hover_sigma_m, plan_deviation, nlos_probability, stale_probability)
        for f in names
    )
    tests = _simulate_static(rng, 1 if quick else 10, 12 if quick else 92, channels) if static else []
    return ZhangCampaign(flights=sims, static=tuple(tests), seed=seed_value)


def _frame(ranges_m: FloatArray, positions_m: FloatArray, time_ms: int) -> bytes:
    return AnchorFrame0.from_ranges(
        ranges_m,
        positions_m=np.clip(positions_m, -8000.0, 8000.0),
        local_time_ms=time_ms,
        system_time_ms=time_ms + 1_000_000,
        voltage_v=4.72,
        node_role=1,
    ).encode()


def campaign_to_dataset(campaign: ZhangCampaign) -> ZhangDataset:
    """The campaign as an :class:`uwbswarm.io.zhang.dataset.ZhangDataset` (frames encoded by the protocol)."""
    per_env: dict[int, dict[str, Flight]] = {}
    for sf in campaign.flights:
        env = sf.flight.environment.number
        meas: list[PointChannel] = []
        chans = sorted(sf.ranges_m)
        for ci, c in enumerate(chans):
            r = sf.ranges_m[c]
            for i in range(r.shape[0]):
                t_ms = int(((i * len(chans) + ci) * _POINT_GAP_S + 600.0) * 1000)
                frame = _frame(r[i], sf.truth_m[c][i], t_ms)
                meas.append(PointChannel.from_si(i + 1, c, r[i], sf.fixes_m[c][i], frame=frame))
        per_env.setdefault(env, {})[sf.flight.folder] = Flight.from_measurements(
            env, sf.flight.folder, sf.planned_m, meas
        )
    envs = {
        e: Environment.from_si(e, zhang_scene(e).anchors, flights) for e, flights in sorted(per_env.items())
    }
    static = tuple(
        StaticCapture.from_bytes(
            _SITE[s.environment], Propagation.parse(s.condition), s.channel, s.distance, s.capture, s.data
        )
        for s in campaign.static
    )
    return ZhangDataset(environments=envs, static=static)


@dataclass(frozen=True, slots=True)
class SyntheticDataset:
    """What :func:`write_synthetic_dataset` wrote.

    Attributes
    ----------
    root : Path
        The ``Data_set/`` folder.
    files : tuple of Path
        Every file, dataset and truth tables.
    campaign : ZhangCampaign
    """

    root: Path
    files: tuple[Path, ...]
    campaign: ZhangCampaign


def write_synthetic_dataset(
    root: str | Path,
    campaign: ZhangCampaign | None = None,
    *,
    seed: int | None = 0,
    quick: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> SyntheticDataset:
    """Simulate (unless given) and write a campaign in the Zhang layout, plus ``Synthetic_truth/`` tables.

    Parameters
    ----------
    root : path-like
        The new ``Data_set/`` folder.
    campaign : ZhangCampaign, optional
        Default ``simulate_zhang_campaign(seed, quick=quick)``.
    seed : int, optional
    quick : bool
    progress : callable, optional
        ``progress(files_done, files_total)`` while the ``Data_set/`` files are written.
    """
    root = check_folder_output(root)
    camp = campaign if campaign is not None else simulate_zhang_campaign(seed, quick=quick)

    def write(tmp: Path) -> list[Path]:
        files = list(write_dataset(tmp, campaign_to_dataset(camp), progress=progress))
        extra = tmp / "Synthetic_truth"
        for sf in camp.flights:
            files.append(sf.truth_table().write(extra / f"{sf.flight.folder}_truth.csv"))
            files.append(sf.inter_table().write(extra / f"{sf.flight.folder}_inter_ranges.csv"))
        return files

    # The tree goes to a temporary folder renamed at the end: a failed run leaves no half dataset.
    return SyntheticDataset(root=root, files=write_folder(root, write), campaign=camp)
