"""Rauch-Tung-Striebel smoothing of a recorded filter run (offline replay).

The pipeline built with ``record=True`` keeps one :class:`Node` per filter time step k: the prior
(x_k^-, P_k^-) after the prediction from step k-1 with Jacobian F_k, and the posterior (x_k, P_k) after that
step's updates. The extended RTS smoother (Rauch, Tung, Striebel 1965; Saerkkae 2013, "Bayesian Filtering and
Smoothing") runs backwards::

    C_k   = P_k F_{k+1}^T (P_{k+1}^-)^-1
    xs_k  = x_k + C_k (xs_{k+1} - x_{k+1}^-)          (angle differences wrapped into [-pi, pi))
    Ps_k  = P_k + C_k (Ps_{k+1} - P_{k+1}^-) C_k^T

This is filterpy's ``KalmanFilter.rts_smoother`` recursion, with the predicted states taken from the filter's
nonlinear prediction f(x_k) (which filterpy's linear form would write as F x_k): the tests check the two agree
on a linear model to 1e-9.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from omnifuse.estimator.state import IMU_YAW_OFFSET, YAW


@dataclass(slots=True)
class Node:
    """One filter step: time, prior (after the prediction with Jacobian ``F``) and posterior."""

    stamp_ns: int
    x_prior: np.ndarray
    P_prior: np.ndarray
    F: np.ndarray
    x_post: np.ndarray | None = None
    P_post: np.ndarray | None = None


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def rts_smooth(nodes: list[Node], angles: tuple[int, ...] = (YAW, IMU_YAW_OFFSET)
               ) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Smoothed states and covariances for every node (posteriors must be set); ``angles``: wrapped indices."""
    n = len(nodes)
    xs: list[np.ndarray] = [np.empty(0)] * n
    Ps: list[np.ndarray] = [np.empty(0)] * n
    last = nodes[-1]
    xs[-1] = last.x_post.copy()  # type: ignore[union-attr]
    Ps[-1] = last.P_post.copy()  # type: ignore[union-attr]
    for k in range(n - 2, -1, -1):
        node, nxt = nodes[k], nodes[k + 1]
        P = node.P_post
        C = np.linalg.solve(nxt.P_prior.T, (P @ nxt.F.T).T).T  # P F^T (P^-)^-1 without an explicit inverse
        dx = xs[k + 1] - nxt.x_prior
        for i in angles:
            dx[i] = _wrap(dx[i])
        x = node.x_post + C @ dx  # type: ignore[operator]
        for i in angles:
            x[i] = _wrap(x[i])
        Pk = P + C @ (Ps[k + 1] - nxt.P_prior) @ C.T  # type: ignore[operator]
        xs[k] = x
        Ps[k] = 0.5 * (Pk + Pk.T)
    return xs, Ps
