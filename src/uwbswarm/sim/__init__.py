"""Simulation: both papers' scenes and flights, closed-loop navigation, synthetic datasets, sweeps.

- :mod:`~uwbswarm.sim.scenes`: the Zhang anchors and planned formations (shipped with the package);
- :mod:`~uwbswarm.sim.formations`: line / V / grid / circle formations; straight, climb, circle, disperse;
- :mod:`~uwbswarm.sim.tiers`: the TIERS UGV / beacon layouts, tags, flights and TDMA ranging;
- :mod:`~uwbswarm.sim.aiding`: urban GNSS and VIO error models;
- :mod:`~uwbswarm.sim.navigation`: point-mass multirotor flown with UWB feedback;
- :mod:`~uwbswarm.sim.lidar`: point clouds and the KD-tree ground-truth tracker;
- :mod:`~uwbswarm.sim.zhang_synth`: synthetic Zhang campaigns and datasets in the authors' layout;
- :mod:`~uwbswarm.sim.tiers_campaign`: the TIERS experiments as tables;
- :mod:`~uwbswarm.sim.sweep`: Monte Carlo sweeps on Dask.
"""

from __future__ import annotations

from uwbswarm.sim.aiding import AidingTrack, GnssModel, VioModel
from uwbswarm.sim.formations import (
    FormationShape,
    circle_flight,
    climb_flight,
    disperse_flight,
    formation_offsets,
    straight_flight,
)
from uwbswarm.sim.lidar import LidarScene, LidarTrack, simulate_point_clouds, track_uav
from uwbswarm.sim.navigation import (
    ClosedLoopResult,
    Feedback,
    Multirotor,
    distance_to_path,
    run_closed_loop,
    run_closed_loop_batch,
)
from uwbswarm.sim.scenes import ZHANG_ANCHORS_CM, Scene, ZhangFlight, planned_flight, zhang_scene
from uwbswarm.sim.sweep import SweepTask, run_sweep, run_task, sweep_tasks
from uwbswarm.sim.tiers import (
    TIERS_SEPARATIONS_M,
    TIERS_SIGMA_M,
    TdmaSchedule,
    TiersFlight,
    sample_path,
    square_path,
    tag_offsets,
    tdma_schedule,
    tiers_scene,
    vertical_path,
)
from uwbswarm.sim.tiers_campaign import (
    TiersCampaign,
    TiersExperiment,
    TiersField,
    simulate_tiers,
    write_tiers,
)
from uwbswarm.sim.zhang_synth import (
    SyntheticDataset,
    SyntheticFlight,
    ZhangCampaign,
    campaign_to_dataset,
    simulate_zhang_campaign,
    write_synthetic_dataset,
)

__all__ = [
    "TIERS_SEPARATIONS_M",
    "TIERS_SIGMA_M",
    "ZHANG_ANCHORS_CM",
    "AidingTrack",
    "ClosedLoopResult",
    "Feedback",
    "FormationShape",
    "GnssModel",
    "LidarScene",
    "LidarTrack",
    "Multirotor",
    "Scene",
    "SweepTask",
    "SyntheticDataset",
    "SyntheticFlight",
    "TdmaSchedule",
    "TiersCampaign",
    "TiersExperiment",
    "TiersField",
    "TiersFlight",
    "VioModel",
    "ZhangCampaign",
    "ZhangFlight",
    "campaign_to_dataset",
    "circle_flight",
    "climb_flight",
    "disperse_flight",
    "distance_to_path",
    "formation_offsets",
    "planned_flight",
    "run_closed_loop",
    "run_closed_loop_batch",
    "run_sweep",
    "run_task",
    "sample_path",
    "simulate_point_clouds",
    "simulate_tiers",
    "simulate_zhang_campaign",
    "square_path",
    "straight_flight",
    "sweep_tasks",
    "tag_offsets",
    "tdma_schedule",
    "tiers_scene",
    "track_uav",
    "vertical_path",
    "write_synthetic_dataset",
    "write_tiers",
    "zhang_scene",
]
