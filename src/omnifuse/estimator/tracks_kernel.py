"""The track-encoder message in one compiled call: prediction, step, bookings and the estimate (the compiled EKF
core only).

A numba call costs about 50-90 ns per argument before any work, and each call from Python its own dispatch. One
joint-state message used to take three (``ekf.predict``, the tracks' step, ``validity.estimate_values`` for its
estimate); :func:`tracks_apply` does all three in one, with the layout's constants, its buffers and its results in
one work array (:func:`make_work`)::

    work = [y (N innovations), residual [m/s], |omega disagreement|, noise scale, NIS, omega_tracks, healthy (1/0)
            (the results: N + RESULTS floats, read back with one ``tolist()`` of a view) | out (8: ekf.tracks_step's)
            | s (N speeds) | the rates (N) | the constants (:func:`pack_constants`)]

It predicts when the pipeline hands it the step (``dt`` > 0: ``Pipeline._advance_dt``, as the IMU's
``imu_kernel.imu_apply`` does), takes the motor rates as the message's tuple (no array built per message), runs
:func:`~omnifuse.estimator.ekf.tracks_step` on C-contiguous views of the packed arrays (numba types them as the
separate arrays, so it runs the same machine code as the generic path's call), books what the unit's generic path
books on every message into the shared slots (``counters.slots``: the diagnostics ``counters.TRACKS_DIAGNOSTICS``
and the innovations, for a layout of at most ``counters.MAX_SLOTTED_TRACKS`` tracks; their health report,
``health.report_slots``), makes the zero-rotation update when the tracks command no rotation (|omega_tracks| below
``zero_rotation_threshold_radps`` on a layout that sees rotation: ``at_rest.zero_rotation_slots`` on the at-rest
unit's state in the slots; at rest the zero-velocity update, ``at_rest.zero_velocity_slots``) and, when the
tracks' update passed its gate, the estimate's values into ``values``
(:func:`~omnifuse.estimator.validity.estimate_values`: the same function as the emitter's call, on the same x, P).
After the step it sets the yaw's own walk and the omega walk's hold it asks for
(``omega_walk.tracks_hold``, Arbitration rule 10: a hold after two consecutive messages whose track update was
applied and whose zero-rotation update was applied with a fresh gyro; none at rest), as ``TracksUnit._walk``.
The unit (:class:`~omnifuse.estimator.sensors.tracks.TracksUnit`) books what the code leaves to it (a gate's count,
the first health report, a changed health state's diagnostic) as its generic path does, in the same order
(``tests/estimator/test_fast_path.py`` checks the two to the bit).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from omnifuse.estimator import ekf
from omnifuse.estimator.counters import (
    S_HEALTH_TRACKS,
    S_INNOVATIONS,
    S_NIS_TRACKS,
    S_REST,
    S_TRACK_DISAGREEMENT,
    S_TRACK_NOISE_SCALE,
    S_TRACK_RESIDUAL,
    S_ZERO_VELOCITY,
)
from omnifuse.estimator.ekf import tracks_step
from omnifuse.estimator.health import CHANGED, UNBOOKED, report_slots
from omnifuse.estimator.jit import jitable
from omnifuse.estimator.models import TRACKS_DOF, TRACKS_PARAMS, TRACKS_SEES_ROTATION, TRACKS_SLIP_MAX, TRACKS_SLIP_MIN
from omnifuse.estimator.sensors.at_rest import ZR_APPLIED, zero_rotation_slots, zero_velocity_slots
from omnifuse.estimator.sensors.omega_walk import tracks_hold
from omnifuse.estimator.sensors.yaw_evidence import AR_R, EV_HAS_T, GN_HAS_T
from omnifuse.estimator.state import YAW
from omnifuse.estimator.validity import estimate_values

OUT = 8  # ekf.tracks_step's out
RESULTS = 6  # after the N innovations: residual, disagreement, noise scale, NIS, omega_tracks, healthy
R_NIS, R_OMEGA, R_HEALTHY = 3, 4, 5  # offsets after the N innovations
_EXTRA = 6  # after the parameters: sigma_s, the "disturbed" residual bound, max_step_s, the zero-rotation threshold,
# whether the tracks' diagnostics are slotted (1/0: counters.TRACKS_DIAGNOSTICS and the innovations), the yaw's
# random-walk density squared while the tracks command rotation (``yaw_noise_rad_rthz`` squared)

# tracks_apply's code: these bits
MOVED = 1  # the track-speed update was tried (the results hold its bookings)
APPLIED = 2  # ... and passed its gate
ZERO_ROTATION = 4  # the tracks command no rotation: the zero-rotation update was made (its bookings the caller's)
VALUES = 8  # ``values`` holds the estimate after this message (estimate_values), its problem code in the bits above
ROTATION_SHIFT = 4  # at_rest.zero_rotation_slots' code (3 bits) from this bit
HEALTH_FIRST = 128  # the tracks' first health report: not booked (Health.report books it)
HEALTH_CHANGED = 256  # the tracks' health changed (its diagnostic: Health.state_changed)
AT_REST = 512  # every track at rest: the zero-velocity update was made (at_rest.zero_velocity_slots' code from
# ROTATION_SHIFT on), nothing else
PROBLEM_SHIFT = 10


def pack_constants(scale: np.ndarray, RO: np.ndarray, A: np.ndarray, outer: np.ndarray, prm: np.ndarray,
                   sigma: float, disturbed_rr: float, max_step_s: float, zero_rotation_radps: float,
                   slotted: bool, yaw_walk2: float) -> np.ndarray:
    """The constants of one layout in one array: scale (N), RO ((N + 1) x N), A (N x 3), a a^T (N x N), the
    ``models.TRACKS_*`` parameters, sigma_s [m/s], the squared residual per degree of freedom above which the
    tracks are "disturbed", the core's ``max_predict_step_s`` and ``zero_rotation_threshold_radps``, whether the
    diagnostics are slotted and the yaw's random-walk density squared while the tracks command rotation."""
    return np.ascontiguousarray(np.concatenate([np.ravel(scale), np.ravel(RO), np.ravel(A), np.ravel(outer),
                                                np.ravel(prm), [sigma, disturbed_rr, max_step_s, zero_rotation_radps,
                                                                1.0 if slotted else 0.0, yaw_walk2]]),
                                dtype=float)


@jitable
def constants_at(n_tracks: int) -> int:
    """Where the constants start in the work array of ``n_tracks`` tracks (after the results and buffers)."""
    return n_tracks + RESULTS + OUT + 2 * n_tracks


def make_work(n_tracks: int, constants: np.ndarray) -> np.ndarray:
    """The work array of ``n_tracks`` tracks: zeroed results and buffers, then ``constants``."""
    return np.concatenate([np.zeros(constants_at(n_tracks)), constants])


@jitable
def tracks_apply(x: np.ndarray, P: np.ndarray, q: np.ndarray, rates: Any, work: np.ndarray, values: np.ndarray,
                 slots: np.ndarray, dt: float, gyro_fresh: bool, gyro_rate: float, stamp: int, gyro_stamp: int) -> int:
    """One joint-state message whose motor ``rates`` (a tuple, the vehicle's track order) passed the unit's
    checks: the prediction by ``dt`` [s] when > 0 (``ekf.predict`` with the core's q, as ``EkfCore.predict``),
    :func:`~omnifuse.estimator.ekf.tracks_step` on the constants packed in ``work``, what the unit books into it
    (module docstring: sqrt(rr) (0 without residual degrees of freedom), the disagreement, sqrt(var) / sigma_s,
    NIS, omega_tracks, healthy = applied and rr within the bound) and, when nothing else updates the state in
    this message, the estimate into ``values`` (with its copy of the slotted diagnostics, ``slots``: the shared
    ``counters.slots``: the diagnostics in them only the IMU's bookings change, so they are the emitter's; this
    call writes the omega walk's hold it asks for and its stamp, ``counters.S_OMEGA_HOLD`` on, outside them).
    Returns the code
    (:data:`MOVED` ...)."""
    n = len(rates)
    constants = work[constants_at(n):]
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
    max_step = constants[o + 2]
    zero_rotation = constants[o + 3]
    slotted = constants[o + 4] != 0.0
    yaw_walk2 = constants[o + 5]
    y = work[0:n]
    r = n
    o = n + RESULTS
    out = work[o:o + OUT]
    o += OUT
    s = work[o:o + n]
    o += n
    r_in = work[o:o + n]
    for i in range(n):
        r_in[i] = rates[i]
    if dt > 0.0:
        ekf.predict(x, P, dt, q, max_step, P[0:0])  # no Jacobian wanted (an empty view: no allocation)
    tracks_step(x, P, r_in, scale, RO, A, outer, prm, gyro_fresh, gyro_rate, s, y, out)
    if out[3] == 0.0:  # every track at rest: AtRestUnit.tracks_still (its bookings the caller's)
        rest = zero_velocity_slots(x, P, slots, stamp, gyro_stamp, gyro_fresh, gyro_rate, prm[TRACKS_SLIP_MIN],
                                   prm[TRACKS_SLIP_MAX])
        # no yaw walk only after an applied update the fresh gyro did not contradict (TracksUnit.apply's generic
        # path, the same)
        q[YAW] = 0.0 if gyro_fresh and rest & ZR_APPLIED else yaw_walk2
        tracks_hold(slots, stamp, False, 0.0)  # no omega walk's hold at rest (rule 10; TracksUnit._walk the same)
        return AT_REST | (rest << ROTATION_SHIFT)
    rr = out[0]
    ok = out[7] != 0.0
    omega = out[1]
    work[r] = math.sqrt(rr) if prm[TRACKS_DOF] > 0.0 else 0.0
    work[r + 1] = out[5]
    work[r + 2] = math.sqrt(out[4]) / sigma
    work[r + R_NIS] = out[6]
    work[r + R_OMEGA] = omega
    healthy = ok and rr <= disturbed_rr
    work[r + R_HEALTHY] = 1.0 if healthy else 0.0
    code = MOVED
    slots[S_ZERO_VELOCITY] = 0.0  # AtRestUnit.tracks_moving's first booking
    if slotted:  # the unit's bookings of the results (TracksUnit.apply's generic path, the same values)
        for i in range(n):
            slots[S_INNOVATIONS + i] = y[i]
        slots[S_TRACK_RESIDUAL] = work[r]
        slots[S_TRACK_DISAGREEMENT] = work[r + 1]
        slots[S_TRACK_NOISE_SCALE] = work[r + 2]
        slots[S_NIS_TRACKS] = work[r + R_NIS]
    ints = slots.view(np.int64)
    booked = report_slots(slots, ints, S_HEALTH_TRACKS, stamp, healthy)  # Health.report("tracks", ...)
    if booked == UNBOOKED:
        code |= HEALTH_FIRST
    elif booked == CHANGED:
        code |= HEALTH_CHANGED
    if ok:
        code |= APPLIED
    if prm[TRACKS_SEES_ROTATION] != 0.0 and abs(omega) < zero_rotation:
        rotation = zero_rotation_slots(x, P, q, slots, stamp, gyro_stamp, gyro_fresh, gyro_rate,
                                       prm[TRACKS_SLIP_MIN], prm[TRACKS_SLIP_MAX])
        # no yaw walk only after an applied track update and zero-rotation update with a fresh gyro (a gated one:
        # the gyro sees a rotation the tracks do not command, which the yaw must be free to follow)
        held = ok and gyro_fresh and rotation & ZR_APPLIED != 0
        q[YAW] = 0.0 if held else yaw_walk2
        tracks_hold(slots, stamp, held, slots[S_REST + AR_R])  # the omega walk's hold (Arbitration rule 10)
        code |= ZERO_ROTATION | (rotation << ROTATION_SHIFT)
    else:  # AtRestUnit.tracks_moving without a zero-rotation update: the gyro noise and the evidence pause
        q[YAW] = yaw_walk2
        tracks_hold(slots, stamp, False, 0.0)
        ints[S_REST + GN_HAS_T] = 0
        ints[S_REST + EV_HAS_T] = 0
    if ok and values.shape[0] > 0:
        code |= VALUES | (estimate_values(x, P, values, slots) << PROBLEM_SHIFT)
    return code


_COMPILED: dict[int, Any] = {}  # number of tracks -> the kernel compiled for a tuple of that many rates


def compiled_tracks_apply(n_tracks: int) -> Any:
    """:func:`tracks_apply` numba-compiled for ``n_tracks`` rates (cached on disk; stale when a source it runs
    changed). Compiled for that one signature: a tuple of other numbers (ints) is converted, never compiled
    anew in the middle of a run."""
    fn = _COMPILED.get(n_tracks)
    if fn is None:
        from numba import types

        from omnifuse.estimator import counters, health, jit, models, state, validity
        from omnifuse.estimator.jit import invalidate_stale_cache, njit
        from omnifuse.estimator.sensors import at_rest, omega_walk, yaw_evidence

        invalidate_stale_cache(__file__, [__file__, ekf.__file__, models.__file__, state.__file__,
                                          validity.__file__, counters.__file__, health.__file__, at_rest.__file__,
                                          yaw_evidence.__file__, omega_walk.__file__, jit.__file__])
        vec, mat, f64, i64 = types.float64[::1], types.float64[:, ::1], types.float64, types.int64
        fn = njit(tracks_apply)
        fn.compile((vec, mat, vec, types.UniTuple(f64, n_tracks), vec, vec, vec, f64, types.boolean, f64, i64,
                    i64))
        fn.disable_compile()
        _COMPILED[n_tracks] = fn
    return fn
