"""Dataset and table I/O: the Zhang 2025 Data_set layout (read, check, write, convert) and tidy range tables.

- :func:`read_dataset` / :func:`check_dataset` read a ``Data_set/`` folder into a :class:`ZhangDataset`
  (environments -> flights -> per-point :class:`PointChannel` and per-channel :class:`FlightStack`; static
  :class:`StaticCapture` tests), with every cross-check problem listed;
- :func:`write_dataset` writes one back in the authors' exact layout (the simulator's route to .mat files);
- :func:`convert_dataset` exports tidy CSV/Parquet tables and TUM trajectories;
- :class:`RangeTable`, :class:`Anchors`, :class:`InterRangeTable`, :class:`TruthTable` are the tidy tables;
- :mod:`uwbswarm.io.mat` reads MATLAB v5 and v7.3 files with MATLAB's shapes.
"""

from __future__ import annotations

from uwbswarm.io.mat import load_mat, load_variable, save_mat, save_mat_v73
from uwbswarm.io.tables import (
    Anchors,
    InterRangeTable,
    RangeTable,
    TruthTable,
    read_anchors,
    read_table,
    write_anchors,
    write_table,
)
from uwbswarm.io.tum import TumTrajectory, read_tum, write_tum, write_tum_tags
from uwbswarm.io.zhang import CheckReport, check_dataset, read_dataset
from uwbswarm.io.zhang_convert import ConvertReport, convert_dataset, static_error_table
from uwbswarm.io.zhang_dataset import Problem, ProblemKind, StaticCapture, ZhangDataset
from uwbswarm.io.zhang_layout import STATIC_TRUE_M, Propagation, Site
from uwbswarm.io.zhang_model import Environment, Flight, FlightStack, PointChannel
from uwbswarm.io.zhang_writer import write_dataset

__all__ = [
    "STATIC_TRUE_M",
    "Anchors",
    "CheckReport",
    "ConvertReport",
    "Environment",
    "Flight",
    "FlightStack",
    "InterRangeTable",
    "PointChannel",
    "Problem",
    "ProblemKind",
    "Propagation",
    "RangeTable",
    "Site",
    "StaticCapture",
    "TruthTable",
    "TumTrajectory",
    "ZhangDataset",
    "check_dataset",
    "convert_dataset",
    "load_mat",
    "load_variable",
    "read_anchors",
    "read_dataset",
    "read_table",
    "read_tum",
    "save_mat",
    "save_mat_v73",
    "static_error_table",
    "write_anchors",
    "write_dataset",
    "write_table",
    "write_tum",
    "write_tum_tags",
]
