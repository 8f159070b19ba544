"""The EKF step functions (pure, in place on x and P) and the filter core the pipeline drives.

Predict (state model :func:`omnifuse.estimator.state.process_model`), split into ``n`` equal steps of at most
``max_step`` so long gaps stay accurate::

    x <- f(x, dt),   P <- F P F^T + Q,   Q = diag(q) dt

Update with innovation y = z - h(x) (yaw components wrapped into [-pi, pi)), Joseph form so that P stays
symmetric positive definite over millions of steps (as filterpy's ExtendedKalmanFilter.update); angles (yaw,
psi) are wrapped into [-pi, pi) after each step::

    S = H P H^T + R,   K = P H^T S^-1,   NIS = y^T S^-1 y
    x <- x + K y,      P <- (I - K H) P (I - K H)^T + K R K^T

A measurement whose NIS exceeds the gate (Mahalanobis distance squared) leaves x and P untouched.

The same functions run as plain numpy (always available) or numba-compiled (``backend = "numba"``, the
``fast`` extra): :func:`kernels` returns either set, and tests check that both agree with each other and with
filterpy to 1e-9.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from omnifuse.errors import OmnifuseError
from omnifuse.estimator.jit import NUMBA_AVAILABLE, invalidate_stale_cache, jitable, njit
from omnifuse.estimator.models import tracks_model
from omnifuse.estimator.state import DIM_X, IMU_YAW_OFFSET, SLIP, YAW, process_model

MAX_SUBSTEPS = 200


@jitable
def predict(x: np.ndarray, P: np.ndarray, dt: float, q: np.ndarray, max_step: float, F_total: np.ndarray) -> None:
    """Propagate x, P by ``dt`` [s] in place; ``F_total`` receives the product of the steps' Jacobians."""
    n = math.ceil(dt / max_step) if dt > max_step else 1
    n = min(n, MAX_SUBSTEPS)
    h = dt / n
    F_total[:, :] = np.eye(DIM_X)
    for _ in range(n):
        xn, F = process_model(x, h)
        Pn = F @ P @ F.T
        for i in range(DIM_X):
            Pn[i, i] += q[i] * h
        P[:, :] = Pn
        x[:] = xn
        F_total[:, :] = F @ F_total


@jitable
def joseph_update(x: np.ndarray, P: np.ndarray, y: np.ndarray, H: np.ndarray, R: np.ndarray,
                  gate_nis: float) -> tuple[float, bool]:
    """Apply innovation y with Jacobian H and noise R, unless its NIS exceeds ``gate_nis`` (0 = no gate)."""
    PHT = P @ H.T
    S = H @ PHT + R
    SI = np.linalg.inv(S)
    nis = float(y @ SI @ y)
    if gate_nis > 0.0 and not nis <= gate_nis:
        return nis, False
    K = PHT @ SI
    x += K @ y
    x[YAW] = (x[YAW] + math.pi) % (2.0 * math.pi) - math.pi
    x[IMU_YAW_OFFSET] = (x[IMU_YAW_OFFSET] + math.pi) % (2.0 * math.pi) - math.pi
    I_KH = np.eye(DIM_X) - K @ H
    Pn = I_KH @ P @ I_KH.T + K @ R @ K.T
    P[:, :] = 0.5 * (Pn + Pn.T)
    return nis, True


@jitable
def update_tracks(x: np.ndarray, P: np.ndarray, z: np.ndarray, A: np.ndarray, R: np.ndarray, gate_nis: float,
                  y: np.ndarray) -> tuple[float, bool]:
    """Track-speed update (``models.tracks_model``); ``y`` receives the per-track innovations [m/s]."""
    h, H = tracks_model(x, A)
    y[:] = z - h
    return joseph_update(x, P, y, H, R, gate_nis)


@jitable
def update_linear(x: np.ndarray, P: np.ndarray, z: np.ndarray, H: np.ndarray, R: np.ndarray, gate_nis: float,
                  wrap_yaw: bool, y: np.ndarray) -> tuple[float, bool]:
    """Update with a linear model h = H x (gyro, IMU yaw, body twist); ``wrap_yaw``: y is an angle."""
    y[:] = z - H @ x
    if wrap_yaw:
        y[0] = (y[0] + math.pi) % (2.0 * math.pi) - math.pi
    return joseph_update(x, P, y, H, R, gate_nis)


@dataclass(frozen=True, slots=True)
class Kernels:
    """One set of step functions: ``name`` is "numba" or "numpy"."""

    name: str
    predict: Any
    update_tracks: Any
    update_linear: Any


_NUMBA_KERNELS: Kernels | None = None
NUMPY_KERNELS = Kernels("numpy", predict, update_tracks, update_linear)


def kernels(backend: str = "auto") -> Kernels:
    """The step functions for ``backend``: "numba" (compiled, cached on disk), "numpy", or "auto"."""
    global _NUMBA_KERNELS
    if backend == "numpy" or (backend == "auto" and not NUMBA_AVAILABLE):
        return NUMPY_KERNELS
    if not NUMBA_AVAILABLE:
        raise OmnifuseError("[filter] backend = \"numba\" needs numba (pip install 'omnifuse[fast]')")
    if _NUMBA_KERNELS is None:
        from omnifuse.estimator import models, state

        invalidate_stale_cache(__file__, [__file__, state.__file__, models.__file__])
        _NUMBA_KERNELS = Kernels("numba", njit(predict), njit(update_tracks), njit(update_linear))
    return _NUMBA_KERNELS


class EkfCore:
    """The EKF's x, P and step functions, with a k clamp (``slip_bounds``) applied after each update."""

    kind = "ekf"

    def __init__(self, x0: np.ndarray, P0: np.ndarray, q: np.ndarray, max_step_s: float,
                 slip_bounds: tuple[float, float], backend: str = "auto") -> None:
        self.x = np.array(x0, dtype=float)
        self.P = np.array(P0, dtype=float)
        self.q = np.asarray(q, dtype=float)
        self.max_step_s = float(max_step_s)
        self.slip_min, self.slip_max = slip_bounds
        self.k = kernels(backend)
        self.F_last = np.eye(DIM_X)  # the last prediction's Jacobian (product over its steps)
        self._y: dict[int, np.ndarray] = {}

    @property
    def backend(self) -> str:
        return self.k.name

    def predict(self, dt: float) -> None:
        self.k.predict(self.x, self.P, dt, self.q, self.max_step_s, self.F_last)

    def update_tracks(self, z: np.ndarray, A: np.ndarray, R: np.ndarray, gate_nis: float) -> tuple[float, bool,
                                                                                                   np.ndarray]:
        y = self._buffer(z.shape[0])
        nis, ok = self.k.update_tracks(self.x, self.P, z, A, R, gate_nis, y)
        if ok:
            self._clamp_slip()
        return nis, ok, y

    def update_linear(self, z: np.ndarray, H: np.ndarray, R: np.ndarray, gate_nis: float,
                      wrap_yaw: bool = False) -> tuple[float, bool, np.ndarray]:
        y = self._buffer(z.shape[0])
        nis, ok = self.k.update_linear(self.x, self.P, z, H, R, gate_nis, wrap_yaw, y)
        if ok:
            self._clamp_slip()
        return nis, ok, y

    def _buffer(self, n: int) -> np.ndarray:
        """The innovation buffer of size n (reused: the returned y is valid until the next update)."""
        y = self._y.get(n)
        if y is None:
            y = self._y[n] = np.zeros(n)
        return y

    def changed(self) -> None:
        """x or P were edited in place (IMU yaw alignment): nothing to refresh for the EKF."""

    def _clamp_slip(self) -> None:
        x = self.x
        k = x[SLIP]
        if k < self.slip_min:
            x[SLIP] = self.slip_min
        elif k > self.slip_max:
            x[SLIP] = self.slip_max
