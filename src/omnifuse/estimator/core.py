"""What a filter core offers the sensor units, and the factory that builds one from ``[filter] kind``.

A core owns the state x and covariance P (layout: :mod:`omnifuse.estimator.state`) and the predict/update
algebra; it knows nothing of messages, sensors or noise policy. Three implement :class:`FilterCore`:

- :class:`omnifuse.estimator.ekf.EkfCore`: the fast path, numba or numpy kernels (``kind = "ekf"``);
- :class:`omnifuse.estimator.reference.FilterpyEkfCore`: filterpy's ExtendedKalmanFilter (the reference);
- :class:`omnifuse.estimator.ukf.UkfCore`: filterpy's UnscentedKalmanFilter.

Every measurement has one code path in the sensor units: the fast core fuses some steps into one kernel call
(``track_statistics``, ``update_tracks_noise``, ``update_gyro_and_yaw``); the other two get the same methods
from :class:`ComposedUpdates`, built from their generic ``update_linear`` / ``update_tracks`` with the same
arithmetic in the same order, so all three give the same result where their algebra agrees.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from omnifuse.estimator.ekf import Kernels
    from omnifuse.estimator.settings import FilterSettings

Update = tuple[float, bool, np.ndarray]
"""(NIS, applied, innovation y): y is the core's buffer, valid until its next update."""


class TracksStep:
    """What one track-encoder step needs besides the state (``ekf.tracks_step``): the motor-rate scale, the
    residual/yaw-rate projector ``RO``, A and a a^T of the layout, the ``models.TRACKS_*`` parameters, and
    buffers for the speeds ``s`` and the results ``out``."""

    __slots__ = ("A", "RO", "out", "outer", "prm", "s", "scale")

    def __init__(self, scale: np.ndarray, RO: np.ndarray, A: np.ndarray, outer: np.ndarray, prm: np.ndarray
                 ) -> None:
        self.scale = np.ascontiguousarray(scale, dtype=float)
        self.RO = np.ascontiguousarray(RO, dtype=float)
        self.A = np.ascontiguousarray(A, dtype=float)
        self.outer = np.ascontiguousarray(outer, dtype=float)
        self.prm = np.ascontiguousarray(prm, dtype=float)
        self.s = np.zeros(self.A.shape[0])
        self.out = np.zeros(8)


class FilterCore(Protocol):
    """The filter core's interface (predict, the gated updates, in-place edits of x and P)."""

    kind: str
    """``[filter] kind`` that selects it: "ekf", "filterpy-ekf" or "ukf"."""
    q: np.ndarray
    """The process noise densities squared in use (Q = diag(q) dt)."""
    kernels: Kernels
    """EKF step functions whose ``predict`` recomputes this core's predictions for RTS smoothing."""

    @property
    def x(self) -> np.ndarray:
        """The state (layout :data:`omnifuse.estimator.state.STATE`), edited in place by the updates."""

    @property
    def P(self) -> np.ndarray:
        """The state covariance."""

    @property
    def backend(self) -> str:
        """What computes it: "numba", "numpy" or "filterpy"."""

    def predict(self, dt: float) -> None:
        """Propagate x, P by ``dt`` seconds (split into steps of at most ``max_predict_step_s``)."""

    def update_linear(self, z: np.ndarray, H: np.ndarray, R: np.ndarray, gate_nis: float,
                      wrap_yaw: bool = False) -> Update:
        """Update with h = H x, unless NIS > ``gate_nis`` (0 = no gate); ``wrap_yaw``: y is an angle."""

    def update_tracks(self, z: np.ndarray, A: np.ndarray, R: np.ndarray, gate_nis: float) -> Update:
        """Track-speed update (``models.tracks_model``, paper Eqs. 1-2) with noise R."""

    def update_tracks_noise(self, z: np.ndarray, A: np.ndarray, var: float, c: float, outer: np.ndarray,
                            gate_nis: float) -> Update:
        """:meth:`update_tracks` with R = var I + c ``outer`` (the c term only when c != 0)."""

    def track_statistics(self, s: np.ndarray, RO: np.ndarray) -> tuple[float, float, float]:
        """(sum of the squared least-squares residuals, the tracks' yaw rate, max |s|) of track speeds ``s``;
        ``RO`` stacks the residual projector over the yaw-rate row of pinv(A)."""

    def tracks_step(self, rates: np.ndarray, step: TracksStep, gyro_fresh: bool, gyro_rate: float
                    ) -> tuple[list[float], np.ndarray | None]:
        """One track-encoder measurement after the prediction (``ekf.tracks_step``): (rr per degree of freedom,
        the tracks' yaw rate, max |s|, updated (1) or at rest (0), var, |omega disagreement|, NIS, applied), and
        the innovations (valid until the next update)."""

    def update_gyro_and_yaw(self, z: np.ndarray, H_gyro: np.ndarray, H_yaw: np.ndarray, R: np.ndarray,
                            gates: np.ndarray) -> tuple[float, bool, float, bool, float]:
        """The gyro rate z[0] then the IMU yaw z[1] (an angle), R (2, 1, 1), gates (2,): (gyro NIS, applied,
        yaw NIS, applied, yaw innovation)."""

    def changed(self) -> None:
        """x or P were edited in place (IMU yaw alignment): refresh what depends on them."""


class ComposedUpdates:
    """:class:`FilterCore`'s fused methods built from a core's generic ``update_linear`` / ``update_tracks``."""

    def update_linear(self, z: np.ndarray, H: np.ndarray, R: np.ndarray, gate_nis: float,
                      wrap_yaw: bool = False) -> Update:
        raise NotImplementedError

    def update_tracks(self, z: np.ndarray, A: np.ndarray, R: np.ndarray, gate_nis: float) -> Update:
        raise NotImplementedError

    def track_statistics(self, s: np.ndarray, RO: np.ndarray) -> tuple[float, float, float]:
        ro = RO @ s
        return float(ro[:-1] @ ro[:-1]), float(ro[-1]), float(np.abs(s).max())

    def update_tracks_noise(self, z: np.ndarray, A: np.ndarray, var: float, c: float, outer: np.ndarray,
                            gate_nis: float) -> Update:
        R = np.eye(z.shape[0]) * var
        if c != 0.0:
            R = R + c * outer
        return self.update_tracks(z, A, R, gate_nis)

    def tracks_step(self, rates: np.ndarray, step: TracksStep, gyro_fresh: bool, gyro_rate: float
                    ) -> tuple[list[float], np.ndarray | None]:
        from omnifuse.estimator.models import TRACKS_GATE, TRACKS_SEES_ROTATION, tracks_noise, tracks_prepare
        from omnifuse.estimator.state import GYRO_BIAS, SLIP

        prm, out = step.prm, step.out
        if tracks_prepare(rates, step.scale, step.RO, prm, step.s, out):
            out[3] = 0.0
            return out.tolist(), None
        x = self.x  # type: ignore[attr-defined]
        rr, omega = float(out[0]), float(out[1])
        omega_tracks = omega if prm[TRACKS_SEES_ROTATION] != 0.0 else 0.0
        var, c, disagreement = tracks_noise(rr, omega_tracks, prm, gyro_fresh, gyro_rate, float(x[GYRO_BIAS]),
                                            float(x[SLIP]))
        nis, ok, y = self.update_tracks_noise(step.s, step.A, var, c, step.outer, float(prm[TRACKS_GATE]))
        out[3:8] = (1.0, var, disagreement, nis, 1.0 if ok else 0.0)
        return out.tolist(), y

    def update_gyro_and_yaw(self, z: np.ndarray, H_gyro: np.ndarray, H_yaw: np.ndarray, R: np.ndarray,
                            gates: np.ndarray) -> tuple[float, bool, float, bool, float]:
        nis, ok, _ = self.update_linear(z[0:1], H_gyro, R[0], float(gates[0]))
        nis_yaw, ok_yaw, y = self.update_linear(z[1:2], H_yaw, R[1], float(gates[1]), True)
        return nis, ok, nis_yaw, ok_yaw, float(y[0])


def make_core(settings: FilterSettings) -> FilterCore:
    """The core that ``settings.kind`` (and ``backend``) names, at the initial state of the state table."""
    from omnifuse.estimator.state import initial_state, noise_densities

    x0, P0 = initial_state(settings)
    q = noise_densities(settings)
    bounds = (settings.rotation_slip_min, settings.rotation_slip_max)
    if settings.kind in ("ukf", "filterpy-ekf"):
        try:
            if settings.kind == "ukf":
                from omnifuse.estimator.ukf import UkfCore as Core
            else:
                from omnifuse.estimator.reference import FilterpyEkfCore as Core
        except ModuleNotFoundError as exc:  # the core install has no filterpy (nor scipy): the [reference] extra
            from omnifuse.errors import OmnifuseError

            raise OmnifuseError(f'[filter] kind = "{settings.kind}" needs filterpy: '
                                f"pip install 'omnifuse[reference]' ({exc})") from None
        return Core(x0, P0, q, settings.max_predict_step_s, bounds)
    from omnifuse.estimator.ekf import EkfCore

    return EkfCore(x0, P0, q, settings.max_predict_step_s, bounds, backend=settings.backend)
