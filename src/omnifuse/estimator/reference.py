"""The reference implementation: the same model run by a plain filterpy ``ExtendedKalmanFilter``.

``[filter] kind = "filterpy-ekf"`` selects it (slow; for checking): tests compare the fast path
(:class:`omnifuse.estimator.ekf.EkfCore`, numba or numpy) against it to 1e-9, and ``tools/bench_filter.py``
times both. The models are the very same functions (:mod:`omnifuse.estimator.state`,
:mod:`omnifuse.estimator.models`); only the predict/update algebra is filterpy's (Joseph form, explicit inverse).
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from omnifuse.estimator.core import ComposedUpdates
from omnifuse.estimator.ekf import MAX_SUBSTEPS, NUMPY_KERNELS
from omnifuse.estimator.models import slip_resolution, tracks_model
from omnifuse.estimator.state import ANGLES, DIM_X, SLIP, process_model, process_noise
from omnifuse.geometry import wrap_angle


def angle_residual(z: np.ndarray, hx: np.ndarray) -> np.ndarray:
    """z - h(x) of a 1-D angle measurement, wrapped into [-pi, pi)."""
    y = np.subtract(z, hx)
    y[0] = wrap_angle(y[0])
    return y


def predict_steps(dt: float, max_step: float) -> tuple[int, float]:
    """How the fast path splits a prediction: ``n`` equal steps of ``h`` [s] (``ekf.predict``)."""
    n = math.ceil(dt / max_step) if dt > max_step else 1
    n = min(n, MAX_SUBSTEPS)
    return n, dt / n


class FilterpyEkfCore(ComposedUpdates):
    """A :class:`~omnifuse.estimator.core.FilterCore` computed by filterpy (the fused updates composed)."""

    kind = "filterpy-ekf"
    backend = "filterpy"
    kernels = NUMPY_KERNELS

    def __init__(self, x0: np.ndarray, P0: np.ndarray, q: np.ndarray, max_step_s: float,
                 slip_bounds: tuple[float, float]) -> None:
        self.ekf = ExtendedKalmanFilter(dim_x=DIM_X, dim_z=1)
        self.ekf.x = np.array(x0, dtype=float)
        self.ekf.P = np.array(P0, dtype=float)
        self.q = np.asarray(q, dtype=float)
        self.max_step_s = max_step_s
        self.slip_min, self.slip_max = slip_bounds
        self._x_next = self.ekf.x
        self.ekf.predict_x = self._predict_x  # the nonlinear f(x) instead of filterpy's F @ x

    @property
    def x(self) -> np.ndarray:
        """filterpy's state (edited in place by the updates)."""
        return self.ekf.x

    @property
    def P(self) -> np.ndarray:
        """filterpy's covariance."""
        return self.ekf.P

    def _predict_x(self, u: object = 0) -> None:
        self.ekf.x = self._x_next

    def predict(self, dt: float) -> None:
        """filterpy's predict, in the fast path's steps (:func:`predict_steps`)."""
        n, h = predict_steps(dt, self.max_step_s)
        for _ in range(n):
            self._x_next, F = process_model(self.ekf.x, h)
            self.ekf.F = F
            self.ekf.Q = process_noise(F, h, self.q)
            self.ekf.predict()

    def _gate(self, y: np.ndarray, H: np.ndarray, R: np.ndarray, gate_nis: float) -> tuple[float, bool]:
        S = H @ self.ekf.P @ H.T + R
        nis = float(y @ np.linalg.inv(S) @ y)
        return nis, not (gate_nis > 0.0 and not nis <= gate_nis)

    def _after(self) -> None:
        x = self.ekf.x
        for i in ANGLES:
            x[i] = wrap_angle(x[i])
        x[SLIP] = min(max(x[SLIP], self.slip_min), self.slip_max)

    def update_tracks(self, z: np.ndarray, A: np.ndarray, R: np.ndarray,
                      gate_nis: float) -> tuple[float, bool, np.ndarray]:
        """filterpy's update with the tracks model, unless gated."""
        h, H = tracks_model(self.ekf.x, A)
        H[:, SLIP] *= slip_resolution(self.ekf.x, self.ekf.P)  # as ekf.update_tracks
        y = z - h
        nis, ok = self._gate(y, H, R, gate_nis)
        if ok:
            self.ekf.update(z, HJacobian=lambda _x: H, Hx=lambda _x: h, R=R)
            self._after()
        return nis, ok, y

    def update_linear(self, z: np.ndarray, H: np.ndarray, R: np.ndarray, gate_nis: float,
                      wrap_yaw: bool = False) -> tuple[float, bool, np.ndarray]:
        """filterpy's update with h = H x, unless gated."""
        residual = angle_residual if wrap_yaw else np.subtract
        y = residual(z, H @ self.ekf.x)
        nis, ok = self._gate(y, H, R, gate_nis)
        if ok:
            self.ekf.update(z, HJacobian=lambda _x: H, Hx=lambda x: H @ x, R=R, residual=residual)
            self._after()
        return nis, ok, y

    def changed(self) -> None:
        """x or P were edited in place (IMU yaw alignment): nothing to refresh here."""
