"""The range-bias table: steady per-node, per-link and per-channel range offsets, read, written and applied.

A two-way range reads long by the delays of its two radios (antenna and processing delays, the offset
between a body's reference point and its antenna); ``uwbswarm calibrate`` estimates them and every estimator
subtracts them. The table has one row per offset:

==============  ================================================================================
column          meaning
==============  ================================================================================
``anchor_id``   the anchor the offset belongs to; empty for a tag's own offset
``tag_id``      the tag the offset belongs to; empty for an anchor's own offset
``channel``     optional: the LinkTrack channel the row holds for; empty (or no column) for every channel
``bias_m``      the offset, m: the range reads this much long
``sigma_m``     optional: its standard deviation, m
``determined``  optional: ``false`` where a calibration could not determine the offset (kept at its
                prior): the radio counts as uncalibrated, and the estimators keep their own priors for it
==============  ================================================================================

A row with only ``anchor_id`` is that anchor's delay, added to every range of the anchor (to tags, and to
other anchors); a row with only ``tag_id`` is the tag's (and so is an ``anchor_id`` row of a node that is
not an anchor of the solve: a network calibration names every node it placed in ``anchor_id``); a row with
both is the offset of that one link on top of the two nodes' own; a row with neither is common to every
range. The correction of a range is the sum of every row that matches it, so one table holds node delays,
link offsets and per-channel rows at once. A node of an inter-node range is taken in the role its id has
there (an anchor of the anchors table, or a tag).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pandas as pd

from uwbswarm.arrays import FloatArray
from uwbswarm.errors import DatasetError
from uwbswarm.io.tables import read_table, write_table

__all__ = ["BIAS_COLUMNS", "RangeBiases", "read_biases"]

#: Columns of the bias table, in the order they are written.
BIAS_COLUMNS = ("anchor_id", "tag_id", "channel", "bias_m", "sigma_m", "determined")
#: Largest offset accepted, m: delays of uncalibrated radios are decimetres; ten metres is no delay.
MAX_BIAS_M = 10.0


def _ids(frame: pd.DataFrame, column: str, source: str) -> FloatArray:
    """An optional id column as float64 with NaN for "any" (whole numbers otherwise)."""
    if column not in frame.columns:
        return np.full(len(frame), np.nan)
    values = pd.to_numeric(frame[column], errors="coerce").to_numpy(np.float64)
    given = frame[column].notna().to_numpy()
    bad = given & (~np.isfinite(values) | (values != np.round(values)))
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise DatasetError(
            f"{source}: column {column!r} must hold whole numbers or be empty; row {row} has "
            f"{frame[column].iloc[row]!r}"
        )
    return np.asarray(values, dtype=np.float64)


@dataclass(frozen=True, slots=True)
class RangeBiases:
    """A validated bias table (see the module docstring).

    Attributes
    ----------
    anchor, tag, channel : (B,) float64
        Ids of each row's anchor, tag and channel; NaN where the row holds for any.
    bias : (B,) float64, m
    sigma : (B,) float64, m
        NaN where not given.
    determined : (B,) bool or None
        False where a calibration kept the row at its prior (None: every row is a measurement).
    """

    anchor: FloatArray
    tag: FloatArray
    channel: FloatArray
    bias: FloatArray
    sigma: FloatArray
    determined: npt.NDArray[np.bool_] | None = None

    def measured(self) -> npt.NDArray[np.bool_]:
        """(B,) the rows that are measurements (not kept at a calibration's prior)."""
        return np.ones(len(self.bias), bool) if self.determined is None else self.determined

    @property
    def node(self) -> FloatArray:
        """(B,) each row's node for :meth:`tags_own`: its tag, else its anchor (NaN for a common row)."""
        return np.asarray(np.where(np.isfinite(self.tag), self.tag, self.anchor), dtype=np.float64)

    def tags_own(self, anchor_ids: npt.ArrayLike | None = None) -> npt.NDArray[np.bool_]:
        """(B,) the rows of a tag's own delay: tag rows, and node rows (one id) of nodes that are not anchors
        of the solve (``anchor_ids``): a network calibration names every node in ``anchor_id``, and nodes it
        placed may range as tags."""
        own = np.isnan(self.anchor) & np.isfinite(self.tag)
        if anchor_ids is None:
            return own
        others = np.isfinite(self.anchor) & np.isnan(self.tag) & ~np.isin(self.anchor, np.asarray(anchor_ids))
        return np.asarray(own | others, dtype=bool)

    def tag_delay_left(self, anchor_ids: npt.ArrayLike | None = None) -> float | None:
        """What a tag's links keep of their common bias once this table is taken off, m, or None when the
        table leaves the tags uncalibrated (rows naming tags, none of them measured; or nothing measured).

        0 when it measured a row naming a tag (:meth:`tags_own`, a link's or a channel's). A table of the
        anchors' delays alone (``anchor_ids``: the solve's) leaves each tag's own delay, and radios alike
        have an anchor's: their mean. (Before, such a table left the tags "calibrated" at 0 with the
        uncalibrated prior's deviation.)"""
        measured = self.measured()
        names_tag = self.tags_own(anchor_ids) | np.isfinite(self.tag)
        if names_tag.any():
            return 0.0 if measured[names_tag].any() else None
        anchor_rows = np.isfinite(self.anchor) & measured
        return float(np.mean(self.bias[anchor_rows])) if anchor_rows.any() else None

    @classmethod
    def from_frame(cls, frame: pd.DataFrame, source: str = "biases") -> RangeBiases:
        """Validate a DataFrame with the columns of the module docstring (``bias_m`` required)."""
        if "bias_m" not in frame.columns:
            raise DatasetError(
                f"{source}: missing column 'bias_m'; expected {', '.join(BIAS_COLUMNS)} (ids may be empty)"
            )
        if "anchor_id" not in frame.columns and "tag_id" not in frame.columns:
            raise DatasetError(
                f"{source}: needs an 'anchor_id' or a 'tag_id' column; found {list(frame.columns)}"
            )
        bias = pd.to_numeric(frame["bias_m"], errors="coerce").to_numpy(np.float64)
        bad = ~np.isfinite(bias) | (np.abs(bias) > MAX_BIAS_M)
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise DatasetError(
                f"{source}: column 'bias_m' must be finite metres within ±{MAX_BIAS_M:g}; row {row} has "
                f"{frame['bias_m'].iloc[row]!r}"
            )
        sigma = (
            pd.to_numeric(frame["sigma_m"], errors="coerce").to_numpy(np.float64)
            if "sigma_m" in frame.columns
            else np.full(len(frame), np.nan)
        )
        determined = None
        if "determined" in frame.columns:
            words = frame["determined"].astype(str).str.strip().str.lower()
            truth = {"true": True, "1": True, "yes": True, "false": False, "0": False, "no": False}
            bad = ~words.isin(list(truth))
            if bad.any():
                row = int(np.flatnonzero(bad.to_numpy())[0])
                raise DatasetError(
                    f"{source}: column 'determined' must be true or false; row {row} has "
                    f"{frame['determined'].iloc[row]!r}"
                )
            determined = words.map(truth).to_numpy(bool)
        out = cls(
            _ids(frame, "anchor_id", source),
            _ids(frame, "tag_id", source),
            _ids(frame, "channel", source),
            bias,
            sigma,
            determined,
        )
        keys = np.column_stack([out.anchor, out.tag, out.channel])
        seen = pd.DataFrame(keys).duplicated(keep=False).to_numpy()
        if seen.any():
            row = int(np.flatnonzero(seen)[0])
            where = ", ".join(
                f"{name}={'any' if np.isnan(v) else int(v)}"
                for name, v in zip(("anchor_id", "tag_id", "channel"), keys[row], strict=True)
            )
            raise DatasetError(f"{source}: two rows for {where}; give one offset per node, link and channel")
        return out

    @classmethod
    def read(cls, path: str | Path) -> RangeBiases:
        """Read biases.csv / .parquet."""
        return cls.from_frame(read_table(path), source=str(path))

    def to_frame(self) -> pd.DataFrame:
        """The table, ids as nullable integers (empty cells where a row holds for any)."""
        data = {
            "anchor_id": pd.array(np.where(np.isnan(self.anchor), 0, self.anchor).astype(np.int64), "Int64"),
            "tag_id": pd.array(np.where(np.isnan(self.tag), 0, self.tag).astype(np.int64), "Int64"),
            "channel": pd.array(np.where(np.isnan(self.channel), 0, self.channel).astype(np.int64), "Int64"),
            "bias_m": self.bias,
            "sigma_m": self.sigma,
        }
        if self.determined is not None and not self.determined.all():
            data["determined"] = self.determined
        frame = pd.DataFrame(data)
        for name, ids in (("anchor_id", self.anchor), ("tag_id", self.tag), ("channel", self.channel)):
            frame.loc[np.isnan(ids), name] = pd.NA
        if np.isnan(self.channel).all():
            frame = frame.drop(columns="channel")
        return frame

    def write(self, path: str | Path) -> Path:
        """Write as CSV or Parquet, by suffix."""
        return write_table(self.to_frame(), path)

    @property
    def has_channels(self) -> bool:
        """Whether some row holds for one channel only."""
        return bool(np.isfinite(self.channel).any())

    def _match(self, column: FloatArray, ids: npt.ArrayLike | None) -> npt.NDArray[np.bool_]:
        """(R, B): whether row b's id in ``column`` is "any" or equals range r's id (NaN ids match "any")."""
        if ids is None:
            return np.broadcast_to(np.isnan(column), (1, len(column)))
        v = np.asarray(ids, dtype=np.float64).reshape(-1, 1)
        return np.asarray(np.isnan(column)[None, :] | (column[None, :] == v), dtype=bool)

    def link_correction(
        self,
        tag_ids: npt.ArrayLike,
        anchor_ids: npt.ArrayLike,
        channels: npt.ArrayLike | None = None,
        solve_anchors: npt.ArrayLike | None = None,
    ) -> FloatArray:
        """Offset (R,) m of anchor-tag ranges: the sum of every matching row (the link's, the two nodes' own,
        the common rows).

        Parameters
        ----------
        tag_ids, anchor_ids : (R,) int
        channels : (R,) int, optional
            Without it only rows for every channel apply.
        solve_anchors : (A,) int, optional
            The solve's anchors: a node row of another id is a tag's own (:meth:`tags_own`).
        """
        t = np.asarray(tag_ids, dtype=np.float64).reshape(-1)
        a = np.asarray(anchor_ids, dtype=np.float64).reshape(-1)
        link = np.isfinite(self.anchor) & np.isfinite(self.tag)
        hit = self._match(self.anchor, a) & self._match(self.tag, t) & self._match(self.channel, channels)
        links = np.asarray((hit & link[None, :]) @ self.bias, dtype=np.float64).reshape(-1) * np.ones(len(t))
        return (
            links
            + self.common(channels, len(t))
            + self.node_correction(a, np.ones(len(a), bool), channels)
            + self.node_correction(t, np.zeros(len(t), bool), channels, solve_anchors)
        )

    def node_correction(
        self,
        ids: npt.ArrayLike,
        anchor_role: npt.ArrayLike,
        channels: npt.ArrayLike | None = None,
        solve_anchors: npt.ArrayLike | None = None,
    ) -> FloatArray:
        """Own offset (R,) m of nodes: their anchor rows (role anchor) or tag rows (role tag; with
        ``solve_anchors``, also node rows of ids that are not anchors of the solve, :meth:`tags_own`), no
        link rows.

        Parameters
        ----------
        ids : (R,) int
        anchor_role : (R,) bool
            Whether each node is an anchor.
        channels : (R,) int, optional
        solve_anchors : (A,) int, optional
        """
        v = np.asarray(ids, dtype=np.float64).reshape(-1, 1)
        role = np.asarray(anchor_role, dtype=bool).reshape(-1, 1)
        as_anchor = (self.anchor[None, :] == v) & np.isnan(self.tag)[None, :]
        own = self.tags_own(solve_anchors)
        as_tag = (self.node[None, :] == v) & own[None, :]
        hit = np.where(role, as_anchor, as_tag) & self._match(self.channel, channels)
        return np.asarray(hit @ self.bias, dtype=np.float64).reshape(-1)

    def common(self, channels: npt.ArrayLike | None, n: int) -> FloatArray:
        """The rows with neither id (common to every range), per range (n,) m."""
        hit = np.isnan(self.anchor) & np.isnan(self.tag)
        match = self._match(self.channel, channels) & hit[None, :]
        return np.asarray(match @ self.bias, dtype=np.float64).reshape(-1) * np.ones(n)

    def correct_ranges(self, frame: pd.DataFrame, solve_anchors: npt.ArrayLike | None = None) -> pd.DataFrame:
        """A range-table frame (``tag_id``, ``anchor_id``, ``range_m`` [, ``channel``]) minus its offsets
        (``solve_anchors``: see :meth:`link_correction`)."""
        if len(frame) == 0:
            return frame
        channels = frame["channel"].to_numpy() if "channel" in frame.columns else None
        t, a = frame["tag_id"].to_numpy(), frame["anchor_id"].to_numpy()
        d = self.link_correction(t, a, channels, solve_anchors)
        return frame.assign(range_m=frame["range_m"].to_numpy(np.float64) - d)

    def correct_inter(
        self, frame: pd.DataFrame, anchor_ids: npt.ArrayLike, solve_anchors: npt.ArrayLike | None = None
    ) -> pd.DataFrame:
        """An inter-node frame (``node_a``, ``node_b``, ``range_m`` [, ``channel``]) with the two nodes' own
        offsets and the common rows removed; a node is an anchor when its id is in ``anchor_ids``
        (``solve_anchors``: see :meth:`node_correction`)."""
        if len(frame) == 0:
            return frame
        channels = frame["channel"].to_numpy() if "channel" in frame.columns else None
        ids = np.asarray(anchor_ids)
        a, b = frame["node_a"].to_numpy(), frame["node_b"].to_numpy()
        d = (
            self.node_correction(a, np.isin(a, ids), channels, solve_anchors)
            + self.node_correction(b, np.isin(b, ids), channels, solve_anchors)
            + self.common(channels, len(frame))
        )
        return frame.assign(range_m=frame["range_m"].to_numpy(np.float64) - d)


def read_biases(path: str | Path) -> RangeBiases:
    """Read a bias table (see the module docstring)."""
    return RangeBiases.read(path)
