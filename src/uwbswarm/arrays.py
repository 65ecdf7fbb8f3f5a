"""The array type aliases every module of uwbswarm annotates with.

A ground-floor module like :mod:`uwbswarm.errors`: it imports only numpy and typing, and every package may
import it. The aliases name the dtype only; shapes and units are written in each function's docstring
(anchors ``(M, 3)`` in m, ranges ``(N, M)`` in m with NaN where no range came, ...).

==============  ===========================  ================================================
alias           type                         used for
==============  ===========================  ================================================
``FloatArray``  ``NDArray[np.float64]``      positions, ranges, covariances, times (SI units)
``IntArray``    ``NDArray[np.int64]``        ids, counts, status codes, indices
``BoolArray``   ``NDArray[np.bool_]``        masks (valid ranges, inliers, accepted updates)
``Arr``         ``NDArray[Any]``             arguments of compiled (numba) kernels, any dtype
==============  ===========================  ================================================
"""

from __future__ import annotations

from typing import Any, TypeAlias

import numpy as np
import numpy.typing as npt

__all__ = ["Arr", "BoolArray", "FloatArray", "IntArray"]

FloatArray: TypeAlias = npt.NDArray[np.float64]
IntArray: TypeAlias = npt.NDArray[np.int64]
BoolArray: TypeAlias = npt.NDArray[np.bool_]
Arr: TypeAlias = npt.NDArray[Any]
