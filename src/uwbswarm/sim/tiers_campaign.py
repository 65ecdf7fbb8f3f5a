"""The experiments of Xianjia et al. 2021 (seed 001) end to end, as tables.

:func:`simulate_tiers` runs

- the simulation study (their Figs. 3-4): every anchor separation (0.6, 1.2 m UGVs; 3, 4, 12, 16 m beacons)
  x every flight (vertical to 30 m; 8 x 8 m squares at 5, 10, 20 m) x feedback (``truth`` gives the
  positioning error of a well-flown path, ``epoch``/``tracked`` close the loop on UWB), one tag, sigma 10 cm;
- the field experiment (their Figs. 5-6): a UAV with two tags above a UGV with four anchors (1.2 m), flown by
  its autopilot along a path climbing to 30 m, with the UWB fix, an urban GNSS receiver and VIO compared with
  the truth and with the lidar ground truth of Algorithm 1.

:func:`write_tiers` stores every flight as tidy tables (``ranges.csv`` with the exchange times, ``truth.csv``
of the tags, ``anchors.csv``, ``estimate.csv``) plus ``summary.csv`` and ``field/`` with the source tracks.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pandas as pd

from uwbswarm.arrays import FloatArray
from uwbswarm.io.outputs import check_folder_output, write_folder
from uwbswarm.io.tables import Anchors, RangeTable, TruthTable, write_anchors, write_table
from uwbswarm.ranging.stats import error_stats
from uwbswarm.sim.aiding import GnssModel, VioModel
from uwbswarm.sim.lidar import simulate_point_clouds, track_uav
from uwbswarm.sim.navigation import ClosedLoopResult, Feedback, run_closed_loop
from uwbswarm.sim.scenes import Scene
from uwbswarm.sim.tiers import TIERS_SEPARATIONS_M, TiersFlight, tiers_scene

__all__ = [
    "FIELD_PATH_M",
    "TiersCampaign",
    "TiersExperiment",
    "TiersField",
    "simulate_tiers",
    "summarise_closed_loop",
    "write_tiers",
]

#: Field flight (m, UGV at the origin): take-off, a leg at 10 m, climb to 20 and 30 m, back down.
FIELD_PATH_M = np.array(
    [
        [0.0, 0.0, 1.0],
        [0.0, 0.0, 10.0],
        [8.0, 0.0, 10.0],
        [8.0, 8.0, 20.0],
        [0.0, 8.0, 30.0],
        [0.0, 0.0, 30.0],
        [0.0, 0.0, 2.0],
    ]
)
_FIELD_SEPARATION_M = 1.2
_LIDAR_RATE_HZ = 10.0


@dataclass(frozen=True, slots=True)
class TiersExperiment:
    """One simulated flight of the study.

    Attributes
    ----------
    separation_m : float, m
    flight : TiersFlight
    scene : Scene
    result : ClosedLoopResult
    """

    separation_m: float
    flight: TiersFlight
    scene: Scene
    result: ClosedLoopResult

    @property
    def name(self) -> str:
        """E.g. ``"square10_1.2m_epoch"``."""
        return f"{self.flight.value}_{self.separation_m:g}m_{self.result.feedback.value}"

    def range_table(self) -> RangeTable:
        """Every exchange: t (s), tag_id, anchor_id, range_m (m)."""
        r = self.result
        keep = np.isfinite(r.ranges_m)
        _, ki, mi = np.nonzero(keep)
        frame = pd.DataFrame(
            {
                "t": r.range_times_s[keep],
                "tag_id": ki,
                "anchor_id": self.scene.anchor_ids[mi],
                "range_m": r.ranges_m[keep],
            }
        ).sort_values("t", kind="stable")
        return RangeTable.from_frame(frame, source=self.name)

    def truth_table(self) -> TruthTable:
        """True tag positions at each round's end: t, tag_id, x, y, z (m)."""
        r = self.result
        tags = r.truth[:, None, :] + r.tag_offsets_m[None]
        n, k, _ = tags.shape
        frame = pd.DataFrame(
            {
                "t": np.repeat(r.times_s, k),
                "tag_id": np.tile(np.arange(k), n),
                "x": tags[..., 0].ravel(),
                "y": tags[..., 1].ravel(),
                "z": tags[..., 2].ravel(),
            }
        )
        return TruthTable.from_frame(frame, source=self.name)


@dataclass(frozen=True, slots=True)
class TiersField:
    """The field experiment: one flight seen by every source.

    Attributes
    ----------
    times_s : (N,) float64, s
    truth : (N, 3) float64, m
    tracks : mapping source -> (N, 3) float64, m
        ``"uwb"``, ``"gnss"``, ``"vio"``, ``"lidar"`` (NaN where the source gave nothing).
    valid : mapping source -> (N,) bool
    """

    times_s: FloatArray
    truth: FloatArray
    tracks: dict[str, FloatArray]
    valid: dict[str, npt.NDArray[np.bool_]]

    def summary(self) -> pd.DataFrame:
        """Per source and axis (xy, z): errors vs truth and vs the lidar ground truth (mean, median, p95)."""
        rows = []
        for src, track in self.tracks.items():
            ok = self.valid[src]
            for ref_name, ref in (("truth", self.truth), ("lidar", self.tracks["lidar"])):
                if src == "lidar" and ref_name == "lidar":
                    continue
                d = np.where(ok[:, None], track - ref, np.nan)
                for axis, e in (("xy", np.linalg.norm(d[:, :2], axis=1)), ("z", np.abs(d[:, 2]))):
                    s = error_stats(e)
                    rows.append(
                        {
                            "source": src,
                            "reference": ref_name,
                            "axis": axis,
                            "valid_share": float(ok.mean()),
                            "mean_m": s.mean_m,
                            "median_m": s.median_m,
                            "p95_m": s.p95_m,
                        }
                    )
        return pd.DataFrame(rows)


@dataclass(frozen=True, slots=True)
class TiersCampaign:
    """Everything :func:`simulate_tiers` ran."""

    experiments: tuple[TiersExperiment, ...]
    field: TiersField | None

    def summary(self) -> pd.DataFrame:
        """Per experiment, metric (positioning / navigation) and axis: mean, median, p95, share > 1 m."""
        return pd.concat([summarise_closed_loop(e) for e in self.experiments], ignore_index=True)


def summarise_closed_loop(exp: TiersExperiment) -> pd.DataFrame:
    """The tidy error summary of one experiment (see :meth:`TiersCampaign.summary`)."""
    r = exp.result
    rows = []
    for metric, xy, z in (
        ("positioning", r.positioning_xy_m, r.positioning_z_m),
        ("navigation", r.navigation_xy_m, r.navigation_z_m),
    ):
        for axis, e in (("xy", xy), ("z", z)):
            s = error_stats(e)
            rows.append(
                {
                    "separation_m": exp.separation_m,
                    "flight": exp.flight.value,
                    "feedback": r.feedback.value,
                    "metric": metric,
                    "axis": axis,
                    "mean_m": s.mean_m,
                    "median_m": s.median_m,
                    "p95_m": s.p95_m,
                    "share_over_1m": s.share_over_1m,
                }
            )
    return pd.DataFrame(rows)


def _field(rng: np.random.Generator, quick: bool) -> TiersField:
    scene = tiers_scene(_FIELD_SEPARATION_M)
    speed = 3.0 if quick else 1.0
    res = run_closed_loop(scene, FIELD_PATH_M, rng, feedback=Feedback.TRUTH, n_tags=2, speed_mps=speed)
    t, truth = res.times_s, res.truth
    gnss = GnssModel().apply(t, truth, rng)
    vio = VioModel().apply(t, truth, rng)
    # The lidar scans at 10 Hz; the rounds come at the TDMA round rate, so scan at the rounds nearest 10 Hz.
    step = max(1, round((t[1] - t[0]) ** -1 / _LIDAR_RATE_HZ)) if len(t) > 1 else 1
    if quick:
        step *= 2
    idx = np.arange(0, len(t), step)
    track = track_uav(
        simulate_point_clouds(truth[idx], rng),
        truth[0],
        float(t[idx[1]] - t[idx[0]]) if len(idx) > 1 else 0.1,
    )
    lidar = np.column_stack([np.interp(t, t[idx], track.positions[:, i]) for i in range(3)])
    tracks = {"uwb": res.estimate, "gnss": gnss.positions, "vio": vio.positions, "lidar": lidar}
    ones = np.ones(len(t), dtype=bool)
    return TiersField(t, truth, tracks, {"uwb": ones, "gnss": gnss.valid, "vio": vio.valid, "lidar": ones})


def simulate_tiers(
    seed: int | np.random.Generator | None = 0,
    *,
    quick: bool = False,
    separations_m: Sequence[float] = TIERS_SEPARATIONS_M,
    flights: Sequence[str | TiersFlight] | None = None,
    feedback: Sequence[str | Feedback] | None = None,
    rate_hz: float = 40.0,
    field: bool = True,
) -> TiersCampaign:
    """Run the seed-001 experiments (module docstring).

    Parameters
    ----------
    seed : int or numpy.random.Generator, optional
    quick : bool
        Vertical and 5 m square only, ``epoch`` feedback, cruise at 3 m/s (a few seconds in all).
    separations_m : sequence of float, m
    flights, feedback : sequences, optional
        Default all flights and ``truth`` + ``epoch`` (``vertical``/``square5`` and ``epoch`` when quick).
    rate_hz : float
        TDMA exchanges per second.
    field : bool
        Also run the field experiment with GNSS, VIO and lidar ground truth.
    """
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    default_flights = ("vertical", "square5") if quick else tuple(TiersFlight)
    default_feedback = ("epoch",) if quick else ("truth", "epoch")
    fl = [TiersFlight.parse(f) for f in (flights if flights is not None else default_flights)]
    fb = [Feedback.parse(f) for f in (feedback if feedback is not None else default_feedback)]
    speed = 3.0 if quick else 1.0
    exps = []
    for f in fl:
        for sep in separations_m:
            scene = tiers_scene(sep)
            for mode in fb:
                res = run_closed_loop(
                    scene, f.waypoints(), rng, feedback=mode, speed_mps=speed, rate_hz=rate_hz
                )
                exps.append(TiersExperiment(float(sep), f, scene, res))
    return TiersCampaign(tuple(exps), _field(rng, quick) if field else None)


def write_tiers(root: str | Path, campaign: TiersCampaign) -> tuple[Path, ...]:
    """Write the campaign as CSV tables under ``root`` (module docstring); returns the files written."""
    root = check_folder_output(root)

    def write(tmp: Path) -> list[Path]:
        files: list[Path] = []
        for exp in campaign.experiments:
            d = tmp / exp.name
            files.append(exp.range_table().write(d / "ranges.csv"))
            files.append(exp.truth_table().write(d / "truth.csv"))
            files.append(write_anchors(Anchors(exp.scene.anchor_ids, exp.scene.anchors), d / "anchors.csv"))
            est = exp.result.estimate
            files.append(
                write_table(
                    pd.DataFrame({"t": exp.result.times_s, "x": est[:, 0], "y": est[:, 1], "z": est[:, 2]}),
                    d / "estimate.csv",
                )
            )
        files.append(write_table(campaign.summary(), tmp / "summary.csv"))
        if campaign.field is not None:
            f = campaign.field
            cols: dict[str, FloatArray] = {
                "t": f.times_s,
                "true_x": f.truth[:, 0],
                "true_y": f.truth[:, 1],
                "true_z": f.truth[:, 2],
            }
            for src, tr in f.tracks.items():
                for i, a in enumerate("xyz"):
                    cols[f"{src}_{a}"] = tr[:, i]
            files.append(write_table(pd.DataFrame(cols), tmp / "field" / "tracks.csv"))
            files.append(write_table(f.summary(), tmp / "field" / "summary.csv"))
        return files

    # The tree goes to a temporary folder renamed at the end: a failed run leaves no half campaign.
    return write_folder(root, write)
