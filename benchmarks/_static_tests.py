"""Load the Zhang static ranging tests as one tidy DataFrame (shared by the error-model benchmark)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import scipy.io

__all__ = ["load_static_samples"]

_DISTANCES_M = {
    "outdoor": (3.0, 6.0, 9.0, 12.0, 15.0, 18.0, 22.376),
    "indoor": (3.0, 6.0, 9.0, 12.0, 15.0, 18.0, 21.0),
}
_FRAME_LEN = 896


def _dis0_m(path: Path) -> np.ndarray:
    hex_rows = scipy.io.loadmat(path)["data_hex"]
    data = np.frombuffer(bytes.fromhex("".join(hex_rows.tolist())), dtype=np.uint8)
    start = np.flatnonzero(data[: len(data) - _FRAME_LEN + 1] == 0x55)
    start = start[(data[start + 1] == 0x00) & (data[start + _FRAME_LEN - 1] == 0xEE)]
    return (data[start + 13].astype(np.int64) | (data[start + 14].astype(np.int64) << 8)) / 100.0


def load_static_samples(root: Path, channels: tuple[int, ...] = (2, 3, 4, 5)) -> pd.DataFrame:
    """Columns environment, condition, channel, true_m, range_m (one row per decoded frame)."""
    parts = []
    base = root / "Technical_validation" / "Range_error"
    for env, dists in _DISTANCES_M.items():
        site = env.capitalize()
        for cond in ("LOS", "NLOS"):
            for ch in channels:
                for k, d in enumerate(dists, start=1):
                    folder = base / f"{site}_Range_error" / f"{site}_{cond}_CH{ch}" / str(k)
                    r = np.concatenate([_dis0_m(p) for p in sorted(folder.glob("data_hex*.mat"))])
                    parts.append(
                        pd.DataFrame(
                            {
                                "environment": env,
                                "condition": cond.lower(),
                                "channel": ch,
                                "true_m": d,
                                "range_m": r,
                            }
                        )
                    )
    return pd.concat(parts, ignore_index=True)
