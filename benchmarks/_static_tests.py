"""Load the Zhang static ranging tests as one tidy DataFrame (shared by the error-model benchmark and tests).

Reads the captures with :func:`uwbswarm.io.read_dataset` and tabulates them with
:func:`uwbswarm.io.static_error_table`, then renames to the columns of :mod:`uwbswarm.ranging.fit`.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from uwbswarm.io import read_dataset, static_error_table

__all__ = ["load_static_samples"]


def load_static_samples(root: Path, channels: tuple[int, ...] = (2, 3, 4, 5)) -> pd.DataFrame:
    """Columns environment, condition (los/nlos), channel, true_m, range_m (one row per frame)."""
    captures = [c for c in read_dataset(root, static=True).static if c.channel in channels]
    table = static_error_table(captures)
    return pd.DataFrame(
        {
            "environment": table["environment"].str.lower(),
            "condition": table["los"].map({True: "los", False: "nlos"}),
            "channel": table["channel"],
            "true_m": table["true_m"],
            "range_m": table["range_m"],
        }
    )
