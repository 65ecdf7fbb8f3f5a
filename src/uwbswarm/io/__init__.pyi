"""Type stub of the lazily loaded package (its names load on first use; see ``__init__.py``)."""

from .bags import BagInfo, BagTables, bag_info, is_bag, read_bag
from .biases import RangeBiases, read_biases
from .estimates import ESTIMATE_SUFFIXES, check_output, write_estimates, write_tum_folder
from .mat import load_mat, load_variable, save_mat, save_mat_v73
from .tables import (
    Anchors,
    InterRangeTable,
    RangeTable,
    TruthTable,
    read_anchors,
    read_table,
    write_anchors,
    write_table,
)
from .tum import TumTrajectory, read_tum, write_tum, write_tum_tags
from .zhang.convert import ConvertReport, convert_dataset, static_error_table
from .zhang.dataset import Problem, ProblemKind, StaticCapture, ZhangDataset
from .zhang.layout import STATIC_TRUE_M, Propagation, Site
from .zhang.model import Environment, Flight, FlightStack, PointChannel
from .zhang.reader import CheckReport, check_dataset, read_dataset
from .zhang.writer import write_dataset

__all__ = [
    "ESTIMATE_SUFFIXES",
    "STATIC_TRUE_M",
    "Anchors",
    "BagInfo",
    "BagTables",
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
    "RangeBiases",
    "RangeTable",
    "Site",
    "StaticCapture",
    "TruthTable",
    "TumTrajectory",
    "ZhangDataset",
    "bag_info",
    "check_dataset",
    "check_output",
    "convert_dataset",
    "is_bag",
    "load_mat",
    "load_variable",
    "read_anchors",
    "read_bag",
    "read_biases",
    "read_dataset",
    "read_table",
    "read_tum",
    "save_mat",
    "save_mat_v73",
    "static_error_table",
    "write_anchors",
    "write_dataset",
    "write_estimates",
    "write_table",
    "write_tum",
    "write_tum_folder",
    "write_tum_tags",
]
