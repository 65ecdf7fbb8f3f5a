"""Constant-velocity motion model of one UAV, and of a cluster of K UAVs stacked.

State of one UAV ``x = [p; v]`` (6,): position p (m) and velocity v (m/s), world frame. Between two epochs
``dt`` seconds apart the velocity is a random walk driven by white acceleration noise of power spectral
density ``q`` (m^2/s^3, the same on each axis):

    x_{n+1} = F x_n + w_n,   F = [[I, dt I], [0, I]],
    Q = cov(w_n) = q [[dt^3/3 I, dt^2/2 I], [dt^2/2 I, dt I]].

Choosing ``q``: the position change a CV model does not predict over ``dt`` has standard deviation
``sqrt(q dt^3 / 3)``; a UAV manoeuvring with accelerations of about ``a`` m/s^2 over about ``tau`` s has
``q ~ a^2 tau``. Our default ``q = 1 m^2/s^3`` is a quadrotor in gentle flight (1 m/s^2 over 1 s).

A cluster of K UAVs stacks the states UAV by UAV: ``X = [x_1; ...; x_K]`` (6K,), with block-diagonal F and Q.
"""

from __future__ import annotations

import numpy as np

from uwbswarm.arrays import FloatArray
from uwbswarm.errors import ConfigError

__all__ = [
    "DEFAULT_MAX_GAP_S",
    "DEFAULT_Q",
    "MAX_Q",
    "STATE_DIM",
    "cluster_cv",
    "cv_process_noise",
    "cv_transition",
]

#: Default acceleration power spectral density, m^2/s^3 (1 m/s^2 manoeuvres over about 1 s).
DEFAULT_Q = 1.0
#: The largest process noise a tracker takes, m²/s³: a 32 m/s change of velocity in one second (one sigma),
#: beyond any UAV's. Above it the CV model no longer holds a track between ranges and the EKF linearises
#: each range about a prediction that can be anywhere (``--q 1e9`` put OK rows 250 m off a 1 m plate).
MAX_Q = 1000.0
#: Seconds without an accepted range after which a track is dropped and started again from a fresh fix: the
#: CV prediction's position std grows as sqrt(q dt³/3), 1.6 m after 2 s at the default q.
DEFAULT_MAX_GAP_S = 2.0
#: State dimension of one UAV (position, velocity).
STATE_DIM = 6


def cv_transition(dt: float) -> FloatArray:
    """CV transition matrix ``F`` (6, 6) for a step of ``dt`` seconds."""
    f = np.eye(STATE_DIM)
    f[:3, 3:] = dt * np.eye(3)
    return f


def cv_process_noise(dt: float, q: float) -> FloatArray:
    """CV process noise ``Q`` (6, 6), m^2 / m^2 s^-1 / m^2 s^-2 blocks, for a step ``dt`` s and PSD ``q``."""
    if q < 0 or dt < 0:
        raise ConfigError(f"process noise needs q >= 0 and dt >= 0; got q={q}, dt={dt}")
    eye = np.eye(3)
    return q * np.block([[dt**3 / 3 * eye, dt**2 / 2 * eye], [dt**2 / 2 * eye, dt * eye]])


def cluster_cv(dt: float, q: float, k: int) -> tuple[FloatArray, FloatArray]:
    """Block-diagonal ``F`` and ``Q`` (6K, 6K) of K UAVs with the same CV model."""
    eye = np.eye(k)
    f = np.asarray(np.kron(eye, cv_transition(dt)), dtype=np.float64)
    return f, np.asarray(np.kron(eye, cv_process_noise(dt, q)), dtype=np.float64)
