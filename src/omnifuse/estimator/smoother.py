"""Rauch-Tung-Striebel smoothing of a recorded filter run (offline replay).

The pipeline built with ``record=True`` keeps, per filter time step k, only the stamp and the posterior
(x_k, P_k) after that step's updates (:class:`Recording`, in preallocated blocks: DIM_X + DIM_X^2 floats a
step), and which process-noise density q it was predicted on with (a copy each time q changes, e.g. when the
gyro bias walk measured at the rests moves, and an index per step). The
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

import itertools
from array import array
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from omnifuse.estimator.state import ANGLES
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
        self.qs: list[np.ndarray] = []  # the distinct densities, in the order the filter used them
        self.q_of_step: array[int] = array("I")  # per step, the index into qs it was predicted with

    def __len__(self) -> int:
        return len(self.stamps)

    def append(self, stamp_ns: int, x: np.ndarray, P: np.ndarray, q: np.ndarray | None = None) -> int:
        """Store step i's stamp and posterior (copied) and the density ``q`` it is predicted on with (None:
        ``qs[0]``); returns i."""
        i = len(self.stamps)
        if q is not None:
            qs = self.qs
            if not qs or not np.array_equal(q, qs[-1]):
                qs.append(q.copy())
            self.q_of_step.append(len(qs) - 1)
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
        """The posterior state of step i."""
        return self._x[i // _BLOCK][i % _BLOCK]

    def P(self, i: int) -> np.ndarray:
        """The posterior covariance of step i."""
        return self._P[i // _BLOCK][i % _BLOCK]


def rts_smooth(x_post: Callable[[int], np.ndarray], P_post: Callable[[int], np.ndarray], n: int, predict: Predict,
               angles: tuple[int, ...] = ANGLES) -> tuple[list[np.ndarray], list[np.ndarray]]:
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


def smooth_recording(rec: Recording, current: tuple[int, np.ndarray, np.ndarray], kernel_predict: Any,
                     q: Sequence[np.ndarray], q_of_step: Sequence[int], max_step_s: float
                     ) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Smoothed states and covariances of every recorded step and the ``current`` one (stamp, x, P), segment
    by segment; the predictions are ``kernel_predict`` (``ekf.predict``) with the densities ``q[q_of_step[k]]``
    that the filter used from step k on (steps beyond ``q_of_step``: ``q[0]``)."""
    n = len(rec) + 1  # the recorded steps, and the current one
    t, current_x, current_P = current
    stamps = [*rec.stamps, t]

    def x_post(k: int) -> np.ndarray:
        return rec.x(k) if k < n - 1 else current_x

    def P_post(k: int) -> np.ndarray:
        return rec.P(k) if k < n - 1 else current_P

    def predict(x: np.ndarray, P: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x_prior, P_prior, F = x.copy(), P.copy(), np.empty_like(P)
        q_k = q[q_of_step[k]] if k < len(q_of_step) else q[0]
        kernel_predict(x_prior, P_prior, (stamps[k + 1] - stamps[k]) * 1e-9, q_k, max_step_s, F)
        return x_prior, P_prior, F

    xs: list[np.ndarray] = []
    Ps: list[np.ndarray] = []
    for a, b in itertools.pairwise([*rec.segment_starts, n]):
        if b > a:
            seg_x, seg_P = rts_smooth(lambda k, a=a: x_post(a + k), lambda k, a=a: P_post(a + k), b - a,
                                      lambda x, P, k, a=a: predict(x, P, a + k))
            xs += seg_x
            Ps += seg_P
    return xs, Ps
