"""Rauch-Tung-Striebel smoothing of a recorded filter run (offline replay).

The pipeline built with ``record=True`` keeps, per filter time step k, only the stamp and the posterior
(x_k, P_k) after that step's updates (:class:`Recording`, in preallocated blocks: 90 floats a step). The
prediction into step k+1 (prior x_{k+1}^-, P_{k+1}^- and Jacobian F_{k+1}) is recomputed from (x_k, P_k) by
the very function the filter used, so it is bit-for-bit the filter's. The extended RTS smoother (Rauch, Tung,
Striebel 1965; Saerkkae 2013, "Bayesian Filtering and Smoothing") then runs backwards::

    C_k   = P_k F_{k+1}^T (P_{k+1}^-)^-1
    xs_k  = x_k + C_k (xs_{k+1} - x_{k+1}^-)          (angle differences wrapped into [-pi, pi))
    Ps_k  = P_k + C_k (Ps_{k+1} - P_{k+1}^-) C_k^T

This is filterpy's ``KalmanFilter.rts_smoother`` recursion, with the prediction taken from the filter's
nonlinear f(x_k) (where filterpy's linear form writes F x_k): the tests check the two agree on a linear model
to 1e-9. A restarted clock (backward time jump) starts a new segment; segments are smoothed separately.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from omnifuse.estimator.state import IMU_YAW_OFFSET, YAW
from omnifuse.geometry import wrap_angle

Predict = Callable[[np.ndarray, np.ndarray, int], tuple[np.ndarray, np.ndarray, np.ndarray]]
_BLOCK = 4096


class Recording:
    """Stamps and posteriors of every filter step, in blocks of preallocated arrays; segment starts marked."""

    def __init__(self, dim: int) -> None:
        self.dim = dim
        self._x: list[np.ndarray] = []
        self._P: list[np.ndarray] = []
        self.stamps: list[int] = []
        self.segment_starts: list[int] = [0]

    def __len__(self) -> int:
        return len(self.stamps)

    def append(self, stamp_ns: int, x: np.ndarray, P: np.ndarray) -> int:
        i = len(self.stamps)
        block, row = divmod(i, _BLOCK)
        if block == len(self._x):
            self._x.append(np.empty((_BLOCK, self.dim)))
            self._P.append(np.empty((_BLOCK, self.dim, self.dim)))
        self._x[block][row] = x
        self._P[block][row] = P
        self.stamps.append(stamp_ns)
        return i

    def new_segment(self) -> None:
        """The next step starts a new segment (time restarted)."""
        if len(self.stamps) not in self.segment_starts:
            self.segment_starts.append(len(self.stamps))

    def x(self, i: int) -> np.ndarray:
        return self._x[i // _BLOCK][i % _BLOCK]

    def P(self, i: int) -> np.ndarray:
        return self._P[i // _BLOCK][i % _BLOCK]


def rts_smooth(x_post: Callable[[int], np.ndarray], P_post: Callable[[int], np.ndarray], n: int, predict: Predict,
               angles: tuple[int, ...] = (YAW, IMU_YAW_OFFSET)) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Smoothed states and covariances of steps 0..n-1.

    ``x_post(k)``, ``P_post(k)``: the filter's posterior at step k; ``predict(x_k, P_k, k)`` returns the prior
    of step k+1 and its Jacobian (x_{k+1}^-, P_{k+1}^-, F_{k+1}); ``angles``: indices wrapped into [-pi, pi).
    """
    xs: list[np.ndarray] = [np.empty(0)] * n
    Ps: list[np.ndarray] = [np.empty(0)] * n
    xs[-1] = x_post(n - 1).copy()
    Ps[-1] = P_post(n - 1).copy()
    for k in range(n - 2, -1, -1):
        x, P = x_post(k), P_post(k)
        x_prior, P_prior, F = predict(x, P, k)
        C = np.linalg.solve(P_prior.T, (P @ F.T).T).T  # P F^T (P^-)^-1 without an explicit inverse
        dx = xs[k + 1] - x_prior
        for i in angles:
            dx[i] = wrap_angle(dx[i])
        xk = x + C @ dx
        for i in angles:
            xk[i] = wrap_angle(xk[i])
        Pk = P + C @ (Ps[k + 1] - P_prior) @ C.T
        xs[k] = xk
        Ps[k] = 0.5 * (Pk + Pk.T)
    return xs, Ps
