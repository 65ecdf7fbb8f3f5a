"""The range-bias table: validation, round trip, and which rows apply to which range."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from uwbswarm.errors import DatasetError
from uwbswarm.io.biases import RangeBiases, read_biases

EXACT_M = 1e-12


def table() -> RangeBiases:
    return RangeBiases.from_frame(
        pd.DataFrame(
            {
                "anchor_id": [1, 2, None, 1, None],
                "tag_id": [None, None, 7, 7, None],
                "channel": [None, None, None, 3, 3],
                "bias_m": [0.1, 0.2, 0.05, 0.01, 0.3],
            }
        )
    )


def test_a_range_gets_the_sum_of_every_matching_row() -> None:
    b = table()
    # anchor 1 + tag 7, no channel: node rows only.
    np.testing.assert_allclose(b.link_correction([7], [1]), [0.15], atol=EXACT_M)
    # channel 3 adds the link row (1, 7, 3) and the common row of channel 3.
    np.testing.assert_allclose(b.link_correction([7, 8], [1, 2], [3, 3]), [0.46, 0.5], atol=EXACT_M)
    # Node offsets of inter-node ranges: anchor 1 to anchor 2; tag 7 to tag 8.
    np.testing.assert_allclose(b.node_correction([1, 7], [True, False]), [0.1, 0.05], atol=EXACT_M)


def test_range_frames_are_corrected() -> None:
    b = table()
    ranges = pd.DataFrame({"epoch": [0, 0], "tag_id": [7, 7], "anchor_id": [1, 2], "range_m": [5.0, 6.0]})
    np.testing.assert_allclose(b.correct_ranges(ranges)["range_m"], [4.85, 5.75], atol=EXACT_M)
    inter = pd.DataFrame({"epoch": [0], "node_a": [1], "node_b": [2], "range_m": [3.0]})
    np.testing.assert_allclose(b.correct_inter(inter, [1, 2])["range_m"], [2.7], atol=EXACT_M)


def test_round_trip(tmp_path: Path) -> None:
    b = table()
    path = b.write(tmp_path / "biases.csv")
    back = read_biases(path)
    for name in ("anchor", "tag", "channel", "bias"):
        np.testing.assert_array_equal(getattr(back, name), getattr(b, name))
    assert back.has_channels


@pytest.mark.parametrize(
    ("frame", "match"),
    [
        (pd.DataFrame({"anchor_id": [1]}), "bias_m"),
        (pd.DataFrame({"channel": [1], "bias_m": [0.1]}), "anchor_id"),
        (pd.DataFrame({"anchor_id": [1.5], "bias_m": [0.1]}), "whole numbers"),
        (pd.DataFrame({"anchor_id": [1], "bias_m": [50.0]}), "within"),
        (pd.DataFrame({"anchor_id": [1, 1], "bias_m": [0.1, 0.2]}), "two rows"),
    ],
)
def test_bad_tables_name_the_problem(frame: pd.DataFrame, match: str) -> None:
    with pytest.raises(DatasetError, match=match):
        RangeBiases.from_frame(frame, source="b.csv")


def test_rows_a_calibration_did_not_determine_leave_the_radios_uncalibrated(tmp_path: Path) -> None:
    """Read back with their marker, such rows keep the pipeline's own priors for their radios (the common
    bias's +0.2 m mean and 0.25 m deviation, 0.1 m per link); determined rows are a calibration (mean 0)."""
    from uwbswarm.estimate import BIAS_SIGMA_M, COMMON_BIAS_MEAN_M, COMMON_BIAS_SIGMA_M
    from uwbswarm.pipeline import SolveOptions
    from uwbswarm.pipeline.quality import bias_priors, common_bias_prior, table_bias_priors

    frame = pd.DataFrame(
        {
            "anchor_id": [1, 2, None],
            "tag_id": [None, None, 5],
            "bias_m": 0.0,
            "sigma_m": 0.3,
            "determined": False,
        }
    )
    frame.to_csv(tmp_path / "kept.csv", index=False)
    kept = RangeBiases.read(tmp_path / "kept.csv")
    assert kept.determined is not None and not kept.determined.any() and kept.tag_delay_left() is None
    assert "determined" in kept.to_frame().columns
    opts = SolveOptions(biases=kept)
    assert bias_priors(opts) == pytest.approx((BIAS_SIGMA_M, COMMON_BIAS_SIGMA_M))
    kept_priors = table_bias_priors(kept, np.array([1, 2]), np.array([5]))
    assert kept_priors == pytest.approx((BIAS_SIGMA_M, COMMON_BIAS_SIGMA_M))
    assert common_bias_prior(opts) == pytest.approx((COMMON_BIAS_MEAN_M, COMMON_BIAS_SIGMA_M))
    measured = RangeBiases.from_frame(frame.drop(columns="determined"))
    assert "determined" not in measured.to_frame().columns
    # solve_ranges states the table's priors for the solve's radios (anchors 1 and 2, tag 5).
    own = table_bias_priors(measured, np.array([1, 2]), np.array([5]))
    assert own == pytest.approx((0.3, 0.3))
    assert common_bias_prior(SolveOptions(biases=measured, bias_sigma=own)) == pytest.approx((0.0, 0.3))
    with pytest.raises(DatasetError, match="column 'determined' must be true or false; row 0 has 'maybe'"):
        RangeBiases.from_frame(frame.assign(determined="maybe"))


def test_a_table_of_the_anchors_delays_alone_leaves_each_tag_its_own() -> None:
    """A network calibration's table names the anchors' delays only: each tag keeps its own delay, which
    radios alike share with the anchors, so the common bias's prior mean is their mean (it was 0, as if the
    tags were calibrated, under the uncalibrated deviation); a row naming a tag calibrates it (0)."""
    from uwbswarm.estimate import COMMON_BIAS_SIGMA_M
    from uwbswarm.pipeline import SolveOptions
    from uwbswarm.pipeline.quality import common_bias_prior, table_bias_priors

    anchors_only = RangeBiases.from_frame(pd.DataFrame({"anchor_id": [1, 2, 3], "bias_m": [0.1, 0.14, 0.18]}))
    assert anchors_only.tag_delay_left() == pytest.approx(0.14)
    priors = table_bias_priors(anchors_only, np.array([1, 2, 3]), np.array([5]))
    assert priors[1] == pytest.approx(COMMON_BIAS_SIGMA_M)  # the tag is not calibrated: its deviation stands
    opts = SolveOptions(biases=anchors_only, bias_sigma=priors)
    assert common_bias_prior(opts) == pytest.approx((0.14, COMMON_BIAS_SIGMA_M))
    with_tag = RangeBiases.from_frame(
        pd.DataFrame({"anchor_id": [1, None], "tag_id": [None, 5], "bias_m": [0.1, 0.2]})
    )
    assert with_tag.tag_delay_left() == 0.0
    assert RangeBiases.from_frame(pd.DataFrame({"tag_id": [5], "bias_m": [0.2]})).tag_delay_left() == 0.0


def test_a_network_calibrations_rows_of_nodes_that_range_as_tags_are_their_own_delays() -> None:
    """A network calibration names every node in ``anchor_id``. Solved with nodes 1-2 as anchors and 5 as a
    tag, node 5's row is the tag's own delay: its ranges take it, and the tags count as calibrated. An
    anchor's row never reaches a tag of the same id (anchor 1 and tag 1 are two radios, as in the Zhang
    flights)."""
    table = RangeBiases.from_frame(pd.DataFrame({"anchor_id": [1, 2, 5], "bias_m": [0.1, 0.2, 0.3]}))
    frame = pd.DataFrame({"tag_id": [5, 5, 1], "anchor_id": [1, 2, 2], "range_m": [3.0, 4.0, 5.0]})
    out = table.correct_ranges(frame, np.array([1, 2]))
    np.testing.assert_allclose(out["range_m"], [3.0 - 0.1 - 0.3, 4.0 - 0.2 - 0.3, 5.0 - 0.2])
    assert table.tag_delay_left(np.array([1, 2])) == 0.0
    # Without the solve's anchors, only the roles of the table count (node 5's row is an anchor's).
    np.testing.assert_allclose(table.correct_ranges(frame)["range_m"], [2.9, 3.8, 4.8])
    inter = pd.DataFrame({"node_a": [5], "node_b": [6], "range_m": [2.0]})
    out = table.correct_inter(inter, np.array([], np.int64), np.array([1, 2]))
    np.testing.assert_allclose(out["range_m"], [2.0 - 0.3])
