"""The alternative filter: filterpy's ``UnscentedKalmanFilter`` on the same models (``[filter] kind = "ukf"``).

Merwe scaled sigma points (alpha, beta, kappa below); the state table's angles (``state.ANGLES``: yaw, psi)
are averaged on the circle and their residuals wrapped. A :class:`~omnifuse.estimator.core.FilterCore` like
:class:`omnifuse.estimator.ekf.EkfCore`, so the sensor units, gating and smoothing are shared; it is slower
(about 2n+1 = 21 model evaluations per step) and serves as a check of the
EKF's linearisation on strongly turning, slipping runs.
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from omnifuse.estimator.core import ComposedUpdates
from omnifuse.estimator.ekf import NUMPY_KERNELS
from omnifuse.estimator.models import tracks_model
from omnifuse.estimator.reference import angle_residual, predict_steps
from omnifuse.estimator.state import ANGLES, DIM_X, SLIP, process_model, process_noise
from omnifuse.geometry import wrap_angle

ALPHA, BETA, KAPPA = 0.5, 2.0, 0.0


def residual_x(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a - b with the angles wrapped."""
    d = np.subtract(a, b)
    for i in ANGLES:
        d[i] = wrap_angle(d[i])
    return d


def state_mean(sigmas: np.ndarray, Wm: np.ndarray) -> np.ndarray:
    """Weighted mean of sigma points, the angles on the circle."""
    x = Wm @ sigmas
    for i in ANGLES:
        x[i] = math.atan2(float(Wm @ np.sin(sigmas[:, i])), float(Wm @ np.cos(sigmas[:, i])))
    return x


def state_add(x: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """x + dx with the angles wrapped."""
    out = np.add(x, dx)
    for i in ANGLES:
        out[i] = wrap_angle(out[i])
    return out


def _angle_mean(sigmas: np.ndarray, Wm: np.ndarray) -> np.ndarray:
    """Weighted circular mean of a 1-D angle measurement's sigma points."""
    return np.array([math.atan2(float(Wm @ np.sin(sigmas[:, 0])), float(Wm @ np.cos(sigmas[:, 0])))])


class UkfCore(ComposedUpdates):
    """x, P and steps by filterpy's UKF; k clamped to ``slip_bounds`` after each update."""

    kind = "ukf"
    backend = "filterpy"
    kernels = NUMPY_KERNELS  # smoothing a UKF run uses the EKF's linearised predictions

    def __init__(self, x0: np.ndarray, P0: np.ndarray, q: np.ndarray, max_step_s: float,
                 slip_bounds: tuple[float, float]) -> None:
        points = MerweScaledSigmaPoints(DIM_X, alpha=ALPHA, beta=BETA, kappa=KAPPA, subtract=residual_x)
        self.ukf = UnscentedKalmanFilter(dim_x=DIM_X, dim_z=1, dt=0.01, hx=None, fx=self._fx, points=points,
                                         x_mean_fn=state_mean, residual_x=residual_x, state_add=state_add)
        self.ukf.x = np.array(x0, dtype=float)
        self.ukf.P = np.array(P0, dtype=float)
        self.q = np.asarray(q, dtype=float)
        self.max_step_s = max_step_s
        self.slip_min, self.slip_max = slip_bounds
        self.changed()

    @property
    def x(self) -> np.ndarray:
        """filterpy's state (edited in place by the updates)."""
        return self.ukf.x

    @property
    def P(self) -> np.ndarray:
        """filterpy's covariance."""
        return self.ukf.P

    def _fx(self, x: np.ndarray, dt: float) -> np.ndarray:
        n, h = predict_steps(dt, self.max_step_s)
        for _ in range(n):
            x, _F = process_model(x, h)
        return x

    def changed(self) -> None:
        """Redraw the sigma points from x, P (after an update or an in-place edit)."""
        self.ukf.P = 0.5 * (self.ukf.P + self.ukf.P.T)
        self.ukf.sigmas_f = self.ukf.points_fn.sigma_points(self.ukf.x, self.ukf.P)

    def predict(self, dt: float) -> None:
        """The unscented predict over ``dt`` (the model stepped as the fast path steps it)."""
        # the noise integrated through the step's dynamics at the mean (state.process_noise), as the EKF's
        self.ukf.Q = process_noise(process_model(self.ukf.x, dt)[1], dt, self.q)
        self.ukf.predict(dt=dt)

    def _update(self, z: np.ndarray, R: np.ndarray, hx: object, angle: bool, gate_nis: float
                ) -> tuple[float, bool, np.ndarray]:
        f = self.ukf
        x0, P0 = f.x.copy(), f.P.copy()
        f.residual_z = angle_residual if angle else np.subtract
        f.z_mean = _angle_mean if angle else None
        f.update(z, R=R, hx=hx)
        y = np.array(f.y, dtype=float)
        nis = float(y @ f.SI @ y)
        if gate_nis > 0.0 and not nis <= gate_nis:
            f.x, f.P = x0, P0
            self.changed()
            return nis, False, y
        f.x[SLIP] = min(max(f.x[SLIP], self.slip_min), self.slip_max)
        for i in ANGLES:
            f.x[i] = wrap_angle(f.x[i])
        self.changed()
        return nis, True, y

    def update_tracks(self, z: np.ndarray, A: np.ndarray, R: np.ndarray,
                      gate_nis: float) -> tuple[float, bool, np.ndarray]:
        """The unscented update with the tracks model, unless gated."""
        return self._update(z, R, lambda s: tracks_model(s, A)[0], False, gate_nis)

    def update_linear(self, z: np.ndarray, H: np.ndarray, R: np.ndarray, gate_nis: float,
                      wrap_yaw: bool = False) -> tuple[float, bool, np.ndarray]:
        """The unscented update with h = H x, unless gated."""
        return self._update(z, R, lambda s: H @ s, wrap_yaw, gate_nis)
