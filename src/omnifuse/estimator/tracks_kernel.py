"""The track-encoder message in one compiled call with few arguments (the compiled EKF core only).

A numba call costs about 50 ns per argument before any work: :func:`ekf.tracks_step <omnifuse.estimator.ekf.
tracks_step>` takes thirteen. Here its constant arrays travel packed in one array (:func:`pack_constants`) and its
buffers in one work array (:data:`WORK` layout below); the kernel unpacks them into C-contiguous views (numba types
them as the separate arrays, so :func:`~omnifuse.estimator.ekf.tracks_step` runs the same machine code on them),
runs it and writes what the unit books into the work array, read back with one ``tolist()``::

    work = [out (8: ekf.tracks_step's) | y (N innovations) | residual [m/s], |omega disagreement|, noise scale,
            healthy (1/0) | s (N speeds)]

The unit (:class:`~omnifuse.estimator.sensors.tracks.TracksUnit`) books them as before: the same floats, the same
order.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from omnifuse.estimator.ekf import tracks_step
from omnifuse.estimator.jit import jitable
from omnifuse.estimator.models import TRACKS_DOF, TRACKS_PARAMS

OUT = 8  # ekf.tracks_step's out
BOOKED = 4  # the residual, the disagreement, the noise scale, healthy
_EXTRA = 2  # after the parameters: sigma_s, the "disturbed" residual bound


def pack_constants(scale: np.ndarray, RO: np.ndarray, A: np.ndarray, outer: np.ndarray, prm: np.ndarray,
                   sigma: float, disturbed_rr: float) -> np.ndarray:
    """The constants of one layout in one array: scale (N), RO ((N + 1) x N), A (N x 3), a a^T (N x N), the
    ``models.TRACKS_*`` parameters, sigma_s [m/s] and the squared residual per degree of freedom above which the
    tracks are "disturbed"."""
    return np.ascontiguousarray(np.concatenate([np.ravel(scale), np.ravel(RO), np.ravel(A), np.ravel(outer),
                                                np.ravel(prm), [sigma, disturbed_rr]]), dtype=float)


def work_size(n_tracks: int) -> int:
    """The length of the work array for ``n_tracks`` tracks."""
    return OUT + n_tracks + BOOKED + n_tracks


@jitable
def tracks_apply(x: np.ndarray, P: np.ndarray, rates: np.ndarray, constants: np.ndarray, work: np.ndarray,
                 gyro_fresh: bool, gyro_rate: float) -> None:
    """:func:`~omnifuse.estimator.ekf.tracks_step` of the motor ``rates`` on the packed ``constants``, then what
    the unit books (module docstring): sqrt(rr) (0 without residual degrees of freedom), the disagreement,
    sqrt(var) / sigma_s, and healthy = applied and rr within the bound."""
    n = rates.shape[0]
    scale = constants[0:n]
    o = n
    RO = constants[o:o + (n + 1) * n].reshape(n + 1, n)
    o += (n + 1) * n
    A = constants[o:o + 3 * n].reshape(n, 3)
    o += 3 * n
    outer = constants[o:o + n * n].reshape(n, n)
    o += n * n
    prm = constants[o:o + TRACKS_PARAMS]
    o += TRACKS_PARAMS
    sigma = constants[o]
    disturbed_rr = constants[o + 1]
    out = work[0:OUT]
    y = work[OUT:OUT + n]
    booked = OUT + n
    s = work[booked + BOOKED:booked + BOOKED + n]
    tracks_step(x, P, rates, scale, RO, A, outer, prm, gyro_fresh, gyro_rate, s, y, out)
    if out[3] == 0.0:
        return
    rr = out[0]
    work[booked] = math.sqrt(rr) if prm[TRACKS_DOF] > 0.0 else 0.0
    work[booked + 1] = out[5]
    work[booked + 2] = math.sqrt(out[4]) / sigma
    work[booked + 3] = 1.0 if (out[7] != 0.0 and rr <= disturbed_rr) else 0.0


_COMPILED: list[Any] = []


def compiled_tracks_apply() -> Any:
    """:func:`tracks_apply`, numba-compiled on first use (cached on disk; stale when a source it runs changed)."""
    if not _COMPILED:
        from omnifuse.estimator import ekf, models, state
        from omnifuse.estimator.jit import invalidate_stale_cache, njit

        invalidate_stale_cache(__file__, [__file__, ekf.__file__, models.__file__, state.__file__])
        _COMPILED.append(njit(tracks_apply))
    return _COMPILED[0]
