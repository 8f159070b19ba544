"""The IMU message's arithmetic in one step (pure math on arrays; numba-compiled with the ``fast`` extra).

What :class:`omnifuse.estimator.sensors.imu.ImuUnit` decides per sensor_msgs/Imu message, computed from the
message's raw numbers and the unit's state held in arrays, so that a compiled backend makes it one call:

- decoding through the mounting: omega_z = r_z . w (r_z: the z row of R_bi) and the base's yaw
  yaw(q / |q| * q_ib) (the same arithmetic as ``inputs.ImuDecoder.gyro_z`` / ``base_yaw``);
- the arbitration of the absolute yaw (rules a-d of ``sensors/imu.py``) with y = wrap(z - yaw - psi)::

      NIS = y^2 / (P_yy + 2 P_ypsi + P_psipsi + R_raw)                        (a, level)
      slope = cov(t, y) / var(t) over the window,  |slope| <= 3 sqrt(P_bg) + r_max   (b, consistency)
      R = R_raw max(1, tau / dt_since_last_fused)                             (c, correlated error)

  the slope window is a ring buffer (t, y) of fixed capacity with running sums of u = t - t0, y, u^2, u y;
- the gyro update (h = omega + b_g) and the fused yaw update (h = yaw + psi), each the EKF's Joseph update
  followed by the k clamp as the core's own calls (:func:`update_pair`: the same arithmetic, for that H);
- the bias walk's accumulators over a rest (n, sum of rates, of squared rates, of variances, of stamps);
- the omega random walk's density measured from the gyro (``sensors/omega_walk.py``, its array ``w``), before
  the updates on the predicted state: :func:`omega_evidence`, which sets ``q[OMEGA]`` (``q``: the core's
  densities; an onset raises it for the next prediction, P itself is not edited).

- the message's bookings (:func:`imu_apply`): its diagnostics, counts and health in the shared slots
  (``counters.S_*``, ``health.report_slots``), which ``Counters``, ``Health`` and the estimates read.

Every function edits its arrays in place and returns small codes; what is rare (warnings, the bias walk's grid
likelihood at the end of a rest, re-anchoring psi, growing the ring, a first report's place in a dict) is left
to the caller.

Layouts: :data:`F_*` (float state), :data:`C_*` (int64 state: ring indices and clocks in ns), :data:`P_*`
(parameters), :data:`O_*` (results of :func:`imu_step`); ``ring`` is (capacity, 2).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from omnifuse.estimator import counters, ekf, health
from omnifuse.estimator.counters import (
    S_CONSISTENT_IMU_YAW,
    S_GATED_IMU_YAW,
    S_HEALTH_GYRO,
    S_HEALTH_IMU_YAW,
    S_INNOVATION_IMU_YAW,
    S_LIMIT_IMU_YAW,
    S_NIS_GYRO,
    S_NIS_IMU_YAW,
    S_OMEGA_WALK,
    S_REPLACED_GYRO,
    S_REPLACED_ORIENTATION,
    S_SLOPE_IMU_YAW,
)
from omnifuse.estimator.health import CHANGED, UNBOOKED, report_slots
from omnifuse.estimator.jit import NUMBA_AVAILABLE, invalidate_stale_cache, jitable, jitable_as, njit, stack_zeros
from omnifuse.estimator.sensors import omega_walk
from omnifuse.estimator.sensors.omega_walk import DENSITY_CHANGED, evidence, take_hold
from omnifuse.estimator.state import ANGLES, DIM_X, GYRO_BIAS, IMU_YAW_OFFSET, OMEGA, SLIP, YAW

FUSED, LEVEL_OFF, INCONSISTENT = 0, 1, 2  # the arbitration's outcomes (sensors/imu.py docstring c, d, b)
OUTCOME = 3           # the outcome's bits in a step's code
REALIGN = 4           # a level offset consistent for imu_yaw_realign_s: re-anchor psi (the caller does)
REST_ENDED = 8        # a rest ended: the bias walk's accumulators hold it (the caller evaluates them)
RING_FULL = 16        # the slope window's ring is full: the caller grows it before the next sample
OMEGA_CHANGED = 32    # the omega walk's density in use changed (q[OMEGA] holds it)
# :func:`imu_apply`'s bookings left to the caller (anything else it booked in the slots itself)
HEALTH_YAW = 64       # the IMU yaw's health: its first report, for ``Health.report``
HEALTH_GYRO = 128     # the gyro's health: its first report, for ``Health.report``
FIRST_REPLACED_GYRO = 256         # the first imu_gyro covariance replaced: its place in the summary's order
FIRST_REPLACED_ORIENTATION = 512  # the same for imu_orientation
BOOK = 1024           # not the common outcome: the caller books the message (counts, health, rare steps)
GRAVITY = 2048        # the gravity check is not done and the rate is quiet: the caller gives it the reading
FIRST_GATED_YAW = 4096     # the first IMU yaw held back: the place of its diagnostic gated/imu_yaw
YAW_STATE_CHANGED = 8192   # the IMU yaw's health state changed (its diagnostic, ``Health.state_changed``)
GYRO_STATE_CHANGED = 16384  # the same for the gyro

_ROWS = 3 * DIM_X     # update_pair's scratch on the stack (a larger state's is allocated)
REBASE_S = 600.0      # the slope window's running sums are re-based this often (keeps them well conditioned)
_TWO_PI = 2.0 * math.pi
_DEG = 180.0 / math.pi  # math.degrees(x) is x * this, to the bit

# float state
F_T0, F_N, F_SU, F_SY, F_SUU, F_SUY = 0, 1, 2, 3, 4, 5          # the slope window's running sums
F_REST_N, F_REST_SUM, F_REST_SQ, F_REST_VAR, F_REST_T = 6, 7, 8, 9, 10  # the rest in progress (bias walk)
NF = 11
# int64 state
C_HEAD, C_COUNT = 0, 1                     # the ring's oldest sample and its number of samples
C_LAST_FUSED, C_HAS_LAST_FUSED = 2, 3      # the correlation clock: the stamp of the last fused yaw [ns]
C_GATED_SINCE, C_HAS_GATED = 4, 5          # the re-anchoring clock: held back (level off) since [ns]
C_REALIGN_NS = 6                           # imu_yaw_realign_s [ns] (0: never)
C_OMEGA_LAST, C_HAS_OMEGA_LAST = 7, 8      # the omega walk's previous gyro reading [ns]
NC = 9
# parameters
P_WINDOW, P_VAR_MIN, P_GATE_GYRO, P_GATE_YAW, P_MAX_RATE, P_CORRELATION = 0, 1, 2, 3, 4, 5
P_SLIP_MIN, P_SLIP_MAX, P_WALK = 6, 7, 8
P_ROW_Z = 9        # 3: the z row of R_bi
P_Q_IB = 12        # 4: the mounting's inverse quaternion (x, y, z, w)
P_OMEGA_WALK = 16  # 1: the omega walk is measured from the gyro (omega_evidence), 0: q[OMEGA] is fixed
P_MAX_STEP = 17    # the core's max_step_s (the prediction's sub-steps, :func:`imu_apply`)
P_GYRO_VAR, P_YAW_VAR = 18, 19  # the configured variances (where a message has none usable, or not used)
P_USE_MESSAGE = 20  # use_message_covariance (1/0)
P_QUIET = 21       # inputs.GravityCheck.QUIET_RADPS: a reading quiet enough for the gravity check [rad/s]
P_JUDGE_FIRST = 22  # the gravity check is done: the yaw is judged on the predicted state (1), else after the gyro
NP_ = 23
# results of imu_step
# (O_Y .. O_CONSISTENT: the diagnostics innovation/imu_yaw, nis/imu_yaw, imu_yaw/slope_deg_per_s,
# imu_yaw/slope_limit_deg_per_s, imu_yaw/consistent)
O_RATE, O_NIS_GYRO, O_OK_GYRO, O_BIAS, O_YAW, O_Y, O_NIS_YAW, O_SLOPE_DEG, O_LIMIT_DEG, O_CONSISTENT = range(10)
O_RATE_VAR, O_YAW_VAR = 10, 11  # the variances :func:`imu_apply` used (its covariance policy's)
NO = 12
# the one work array of :func:`imu_apply`: the float state, the parameters, the omega walk, the results
W_F = 0
W_P = W_F + NF
W_W = W_P + NP_
W_O = W_W + omega_walk.NW
W_C = W_O + NO       # the int64 state (NC slots, read as int64: ``work[W_C:W_C + NC].view(np.int64)``)
W_RING = W_C + NC    # the ring, (capacity, 2) row-major, to the end of the array


@jitable
def slope_clear(f: np.ndarray, c: np.ndarray) -> None:
    """Empty the slope window."""
    c[C_HEAD] = 0
    c[C_COUNT] = 0
    f[F_N] = 0.0
    f[F_SU] = 0.0
    f[F_SY] = 0.0
    f[F_SUU] = 0.0
    f[F_SUY] = 0.0


def _slope_add_loops(ring: np.ndarray, f: np.ndarray, c: np.ndarray, t: float, y: float, window_s: float,
                     var_min: float) -> tuple[float, bool]:
    # :func:`slope_add` as numba compiles it; uncompiled, the rare steps (a re-basing, an empty window)
    cap = ring.shape[0]
    head = c[C_HEAD]
    count = c[C_COUNT]
    t_last = ring[(head + count - 1) % cap, 0] if count > 0 else 0.0
    if count == 0 or t - f[F_T0] > REBASE_S or t < t_last:
        if count > 0 and t >= t_last:
            t0 = ring[head, 0]
            su = 0.0
            sy = 0.0
            suu = 0.0
            suy = 0.0
            for k in range(count):
                i = (head + k) % cap
                u = ring[i, 0] - t0
                su += u
                sy += ring[i, 1]
                suu += u * u
                suy += u * ring[i, 1]
            f[F_T0] = t0
            f[F_N] = float(count)
            f[F_SU] = su
            f[F_SY] = sy
            f[F_SUU] = suu
            f[F_SUY] = suy
        else:
            slope_clear(f, c)
            head = 0
            count = 0
            f[F_T0] = t
    i = (head + count) % cap
    ring[i, 0] = t
    ring[i, 1] = y
    count += 1
    t0 = f[F_T0]
    u = t - t0
    f[F_N] += 1.0
    f[F_SU] += u
    f[F_SY] += y
    f[F_SUU] += u * u
    f[F_SUY] += u * y
    start = t - window_s
    while ring[head, 0] < start:
        t_old = ring[head, 0]
        y_old = ring[head, 1]
        u = t_old - t0
        f[F_N] -= 1.0
        f[F_SU] -= u
        f[F_SY] -= y_old
        f[F_SUU] -= u * u
        f[F_SUY] -= u * y_old
        head = (head + 1) % cap
        count -= 1
    c[C_HEAD] = head
    c[C_COUNT] = count
    n = f[F_N]
    if n <= 10.0:
        return 0.0, False
    mu = f[F_SU] / n
    var_t = f[F_SUU] / n - mu * mu
    if var_t <= var_min:
        return 0.0, False
    return (f[F_SUY] / n - mu * f[F_SY] / n) / var_t, True


@jitable_as(_slope_add_loops)
def slope_add(ring: np.ndarray, f: np.ndarray, c: np.ndarray, t: float, y: float, window_s: float,
              var_min: float) -> tuple[float, bool]:
    """Add (t [s], y) to the window of the last ``window_s``: (the least-squares slope [1/s], valid). Not valid
    until the window holds more than 10 samples whose variance in t exceeds ``var_min`` (samples spread over at
    least about half the window). The ring must have room for one more sample.

    Uncompiled, the common step on Python floats (numpy's scalars cost more per operation), each sum's
    operations as the compiled form's; a re-basing or an empty window is the compiled form's code, run plain."""
    cap = ring.shape[0]
    head = c.item(C_HEAD)
    count = c.item(C_COUNT)
    if count == 0:
        return _slope_add_loops(ring, f, c, t, y, window_s, var_min)
    t0, n, su, sy, suu, suy = f[F_T0:F_SUY + 1].tolist()
    if t - t0 > REBASE_S or t < ring.item((head + count - 1) % cap, 0):
        return _slope_add_loops(ring, f, c, t, y, window_s, var_min)
    i = (head + count) % cap
    ring[i, 0] = t
    ring[i, 1] = y
    count += 1
    u = t - t0
    n += 1.0
    su += u
    sy += y
    suu += u * u
    suy += u * y
    start = t - window_s
    while ring.item(head, 0) < start:
        u = ring.item(head, 0) - t0
        y_old = ring.item(head, 1)
        n -= 1.0
        su -= u
        sy -= y_old
        suu -= u * u
        suy -= u * y_old
        head = (head + 1) % cap
        count -= 1
    f[F_N:F_SUY + 1] = (n, su, sy, suu, suy)
    c[C_HEAD] = head
    c[C_COUNT] = count
    if n <= 10.0:
        return 0.0, False
    mu = su / n
    var_t = suu / n - mu * mu
    if var_t <= var_min:
        return 0.0, False
    return (suy / n - mu * sy / n) / var_t, True


def _arbitrate_loops(x: np.ndarray, P: np.ndarray, yaw: float, raw_var: float, stamp: int, t: float,
                     ring: np.ndarray, f: np.ndarray, c: np.ndarray, p: np.ndarray, out: np.ndarray
                     ) -> tuple[int, float]:
    # :func:`arbitrate` as numba compiles it (on the arrays' elements)
    y = (yaw - x[YAW] - x[IMU_YAW_OFFSET] + math.pi) % _TWO_PI - math.pi
    nis = y * y / (P[YAW, YAW] + 2.0 * P[YAW, IMU_YAW_OFFSET] + P[IMU_YAW_OFFSET, IMU_YAW_OFFSET] + raw_var)
    slope, valid = slope_add(ring, f, c, t, y, p[P_WINDOW], p[P_VAR_MIN])
    limit = 3.0 * math.sqrt(max(P[GYRO_BIAS, GYRO_BIAS], 0.0)) + p[P_MAX_RATE]
    consistent = not valid or abs(slope) <= limit
    out[O_Y] = y
    out[O_NIS_YAW] = nis
    out[O_SLOPE_DEG] = slope * _DEG if valid else 0.0
    out[O_LIMIT_DEG] = limit * _DEG if math.isfinite(limit) else 0.0
    out[O_CONSISTENT] = 1.0 if consistent else 0.0
    code = 0
    var = raw_var
    gate = p[P_GATE_YAW]
    if not consistent:
        code = INCONSISTENT
        c[C_HAS_GATED] = 0  # a disturbance in progress: never re-anchor onto it
    elif not (gate <= 0.0 or nis <= gate):
        code = LEVEL_OFF
        if c[C_HAS_GATED] == 0:
            c[C_GATED_SINCE] = stamp
            c[C_HAS_GATED] = 1
        elif c[C_REALIGN_NS] != 0 and stamp - c[C_GATED_SINCE] > c[C_REALIGN_NS]:
            code |= REALIGN
            c[C_HAS_GATED] = 0
            slope_clear(f, c)
    else:
        c[C_HAS_GATED] = 0
        has_last = c[C_HAS_LAST_FUSED] != 0
        last = c[C_LAST_FUSED]
        c[C_LAST_FUSED] = stamp
        c[C_HAS_LAST_FUSED] = 1
        tau = p[P_CORRELATION]
        if tau > 0.0 and has_last and stamp > last:
            var *= max(1.0, tau / ((stamp - last) * 1e-9))
    if c[C_COUNT] >= ring.shape[0]:
        code |= RING_FULL
    return code, var


@jitable_as(_arbitrate_loops)
def arbitrate(x: np.ndarray, P: np.ndarray, yaw: float, raw_var: float, stamp: int, t: float, ring: np.ndarray,
              f: np.ndarray, c: np.ndarray, p: np.ndarray, out: np.ndarray) -> tuple[int, float]:
    """Rules a-d on the current x, P: (code, the variance to fuse with). The code holds the outcome (FUSED,
    LEVEL_OFF, INCONSISTENT), REALIGN (the window and the re-anchoring clock are then already reset) and
    RING_FULL; ``out`` receives O_Y .. O_CONSISTENT (the slope and its limit in deg/s, 0 when none or
    unbounded). The clocks are booked here. (Uncompiled, on Python floats and ints: the same arithmetic.)"""
    y = (yaw - x.item(YAW) - x.item(IMU_YAW_OFFSET) + math.pi) % _TWO_PI - math.pi
    nis = y * y / (P.item(YAW, YAW) + 2.0 * P.item(YAW, IMU_YAW_OFFSET)
                   + P.item(IMU_YAW_OFFSET, IMU_YAW_OFFSET) + raw_var)
    slope, valid = slope_add(ring, f, c, t, y, p.item(P_WINDOW), p.item(P_VAR_MIN))
    limit = 3.0 * math.sqrt(max(P.item(GYRO_BIAS, GYRO_BIAS), 0.0)) + p.item(P_MAX_RATE)
    consistent = not valid or abs(slope) <= limit
    out[O_Y:O_CONSISTENT + 1] = (y, nis, slope * _DEG if valid else 0.0,
                                 limit * _DEG if math.isfinite(limit) else 0.0, 1.0 if consistent else 0.0)
    code = 0
    var = raw_var
    gate = p.item(P_GATE_YAW)
    if not consistent:
        code = INCONSISTENT
        c[C_HAS_GATED] = 0  # a disturbance in progress: never re-anchor onto it
    elif not (gate <= 0.0 or nis <= gate):
        code = LEVEL_OFF
        if c.item(C_HAS_GATED) == 0:
            c[C_GATED_SINCE] = stamp
            c[C_HAS_GATED] = 1
        elif c.item(C_REALIGN_NS) != 0 and stamp - c.item(C_GATED_SINCE) > c.item(C_REALIGN_NS):
            code |= REALIGN
            c[C_HAS_GATED] = 0
            slope_clear(f, c)
    else:
        c[C_HAS_GATED] = 0
        has_last = c.item(C_HAS_LAST_FUSED) != 0
        last = c.item(C_LAST_FUSED)
        c[C_LAST_FUSED] = stamp
        c[C_HAS_LAST_FUSED] = 1
        tau = p.item(P_CORRELATION)
        if tau > 0.0 and has_last and stamp > last:
            var *= max(1.0, tau / ((stamp - last) * 1e-9))
    if c.item(C_COUNT) >= ring.shape[0]:
        code |= RING_FULL
    return code, var


@jitable
def rest_add(f: np.ndarray, t: float, rate: float, var: float, at_rest: bool) -> bool:
    """A gyro reading for the bias walk: accumulated while at rest; True when it ends a rest (the accumulators
    then hold the rest, for the caller to evaluate and reset)."""
    if at_rest:
        f[F_REST_N] += 1.0
        f[F_REST_SUM] += rate
        f[F_REST_SQ] += rate * rate
        f[F_REST_VAR] += var
        f[F_REST_T] += t
        return False
    return f[F_REST_N] != 0.0


@jitable
def base_yaw(qx: float, qy: float, qz: float, qw: float, norm: float, p: np.ndarray) -> float:
    """The yaw of base_link [rad] from the IMU's orientation q of norm ``norm``: yaw(q / |q| * q_ib)
    (``geometry.quat_multiply`` then ``geometry.yaw_from_quat``, the same arithmetic)."""
    ax, ay, az, aw = qx / norm, qy / norm, qz / norm, qw / norm
    bx, by, bz, bw = p[P_Q_IB], p[P_Q_IB + 1], p[P_Q_IB + 2], p[P_Q_IB + 3]
    x = aw * bx + ax * bw + ay * bz - az * by
    y = aw * by - ax * bz + ay * bw + az * bx
    z = aw * bz + ax * by - ay * bx + az * bw
    w = aw * bw - ax * bx - ay * by - az * bz
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _update_pair_loops(x: np.ndarray, P: np.ndarray, a: int, b: int, z: float, var: float, gate: float, wrap: bool,
                       p: np.ndarray) -> tuple[float, bool]:
    n = P.shape[0]
    y = z - (x[a] + x[b])
    if wrap:
        y = (y + math.pi) % _TWO_PI - math.pi
    rows = stack_zeros(_ROWS, 3 * n)  # P H^T, H P, K (rows of n; on the stack: no allocation, no views)
    HP = n
    K = 2 * n
    for i in range(n):
        rows[i] = P[i, a] + P[i, b]
        rows[HP + i] = P[a, i] + P[b, i]
    S = (rows[a] + rows[b]) + var
    si = 1.0 / S
    nis = y * si * y
    if gate > 0.0 and not nis <= gate:
        return nis, False
    for i in range(n):
        k = rows[i] * si
        rows[K + i] = k
        x[i] += k * y
    for i in ANGLES:
        x[i] = (x[i] + math.pi) % _TWO_PI - math.pi
    for i in range(n):
        ki = rows[K + i]
        phi = rows[i]
        ksi = ki * S
        for j in range(i, n):
            kj = rows[K + j]
            v_ij = P[i, j] - ki * rows[HP + j] - phi * kj + ksi * kj
            v_ji = P[j, i] - kj * rows[HP + i] - rows[j] * ki + (kj * S) * ki
            v = 0.5 * (v_ij + v_ji)
            P[i, j] = v
            P[j, i] = v
    if x[SLIP] < p[P_SLIP_MIN]:
        x[SLIP] = p[P_SLIP_MIN]
    elif x[SLIP] > p[P_SLIP_MAX]:
        x[SLIP] = p[P_SLIP_MAX]
    return nis, True


@jitable_as(_update_pair_loops)
def update_pair(x: np.ndarray, P: np.ndarray, a: int, b: int, z: float, var: float, gate: float, wrap: bool,
                p: np.ndarray) -> tuple[float, bool]:
    """The EKF's gated Joseph update (:func:`omnifuse.estimator.ekf.joseph_update` after ``update_linear``) for
    h = x_a + x_b (the gyro: omega + b_g, the IMU yaw: yaw + psi), R = ``var``, then the angles wrapped and the
    k clamp, with the products of H = e_a + e_b written out (P H^T a column sum, H P a row sum)::

        y = z - x_a - x_b (wrapped if ``wrap``),  PH = P[:, a] + P[:, b],  HP = P[a] + P[b]
        S = PH_a + PH_b + R,  K = PH / S
        P <- P - K HP - PH K^T + S K K^T   (the Joseph form (I - K H) P (I - K H)^T + R K K^T multiplied
                                            out; symmetrised: (P + P^T) / 2)

    Every written-out product has a single non-zero term (S^-1 of a 1 x 1 S is 1 / S), so the result is that of
    the general kernel to the bit, in O(n^2) (compiled: loops over the upper triangle). Uncompiled, the scalars
    are Python floats (numpy's scalars cost more per operation) and the matrix sums are taken in place, each
    element's operations in the same order."""
    y = z - (x.item(a) + x.item(b))
    if wrap:
        y = (y + math.pi) % _TWO_PI - math.pi
    PH = P[:, a] + P[:, b]
    HP = P[a] + P[b]
    S = (PH.item(a) + PH.item(b)) + var
    si = 1.0 / S
    nis = y * si * y
    if gate > 0.0 and not nis <= gate:
        return nis, False
    K = PH * si
    x += K * y
    for i in ANGLES:
        x[i] = (x.item(i) + math.pi) % _TWO_PI - math.pi
    Kc = K[:, None]  # outer products by broadcasting (np.outer's products, without its calls)
    Pn = P - Kc * HP
    Pn -= PH[:, None] * K
    Pn += (Kc * S) * K
    np.add(Pn, Pn.T, out=P)  # (P + P^T) / 2 written into P: the same sum, then the same product
    P *= 0.5
    k = x.item(SLIP)
    if k < p.item(P_SLIP_MIN):
        x[SLIP] = p.item(P_SLIP_MIN)
    elif k > p.item(P_SLIP_MAX):
        x[SLIP] = p.item(P_SLIP_MAX)
    return nis, True


def _omega_evidence_loops(x: np.ndarray, P: np.ndarray, q: np.ndarray, w: np.ndarray, c: np.ndarray, stamp: int,
                          rate: float, var: float) -> int:
    # :func:`omega_evidence` as numba compiles it (the int clock as int64)
    last = c[C_OMEGA_LAST]
    has_last = c[C_HAS_OMEGA_LAST] != 0
    c[C_OMEGA_LAST] = stamp
    c[C_HAS_OMEGA_LAST] = 1
    dt = (stamp - last) * 1e-9 if has_last and stamp > last else 0.0
    return evidence(x, P, q, w, dt, stamp * 1e-9, rate, var)


@jitable_as(_omega_evidence_loops)
def omega_evidence(x: np.ndarray, P: np.ndarray, q: np.ndarray, w: np.ndarray, c: np.ndarray, stamp: int,
                   rate: float, var: float) -> int:
    """The gyro reading ``rate`` at ``stamp`` [ns] for the omega walk (``omega_walk.evidence``, on the
    predicted x, P), the time since the previous one from the int clock in ``c``: the ``omega_walk`` bits.
    (Uncompiled, the clock read as Python ints.)"""
    last = c.item(C_OMEGA_LAST)
    has_last = c.item(C_HAS_OMEGA_LAST) != 0
    c[C_OMEGA_LAST] = stamp
    c[C_HAS_OMEGA_LAST] = 1
    dt = (stamp - last) * 1e-9 if has_last and stamp > last else 0.0
    return evidence(x, P, q, w, dt, stamp * 1e-9, rate, var)


@jitable
def imu_step(x: np.ndarray, P: np.ndarray, q: np.ndarray, ring: np.ndarray, f: np.ndarray, c: np.ndarray,
             p: np.ndarray, w: np.ndarray, out: np.ndarray, wx: float, wy: float, wz: float, rate_var: float,
             qx: float, qy: float, qz: float, qw: float, norm: float, yaw_var: float, stamp: int, at_rest: bool,
             judge_first: bool) -> int:
    """One IMU message with a usable gyro rate and orientation, psi aligned: the omega walk's evidence (if
    ``p[P_OMEGA_WALK]``), the gyro update and the arbitrated yaw update. ``judge_first``: the yaw is judged on
    the predicted state and both updates follow (the common case); else the gyro update comes first and the yaw
    is judged after it. Returns the arbitration's code (with REST_ENDED, OMEGA_CHANGED); ``out`` receives
    O_RATE, O_NIS_GYRO, O_OK_GYRO, O_BIAS (b_g after the gyro update), O_YAW and what :func:`arbitrate`
    gives."""
    rate = p[P_ROW_Z] * wx + p[P_ROW_Z + 1] * wy + p[P_ROW_Z + 2] * wz
    code = 0
    if p[P_OMEGA_WALK] != 0.0 and omega_evidence(x, P, q, w, c, stamp, rate, rate_var) & DENSITY_CHANGED:
        code = OMEGA_CHANGED
    yaw = base_yaw(qx, qy, qz, qw, norm, p)
    t = stamp * 1e-9
    fused_var = yaw_var
    if judge_first:
        judged, fused_var = arbitrate(x, P, yaw, yaw_var, stamp, t, ring, f, c, p, out)
        code |= judged
    nis, ok = update_pair(x, P, OMEGA, GYRO_BIAS, rate, rate_var, p[P_GATE_GYRO], False, p)
    out[O_BIAS] = x[GYRO_BIAS]
    if not judge_first:
        judged, fused_var = arbitrate(x, P, yaw, yaw_var, stamp, t, ring, f, c, p, out)
        code |= judged
    if (code & OUTCOME) == FUSED:
        update_pair(x, P, YAW, IMU_YAW_OFFSET, yaw, fused_var, 0.0, True, p)
    out[O_RATE] = rate
    out[O_NIS_GYRO] = nis
    out[O_OK_GYRO] = 1.0 if ok else 0.0
    out[O_YAW] = yaw
    if ok and p[P_WALK] != 0.0 and rest_add(f, t, rate, rate_var, at_rest):
        code |= REST_ENDED
    return code


@jitable
def imu_apply(x: np.ndarray, P: np.ndarray, q: np.ndarray, work: np.ndarray, dt: float, wx: float, wy: float,
              wz: float, rate_var: float, qx: float, qy: float, qz: float, qw: float, cov8: float, stamp: int,
              at_rest: bool, slots: np.ndarray) -> int:
    """One IMU message (a usable gyro rate and orientation, psi aligned) in one call: its covariance policy,
    the prediction, :func:`imu_step` (the orientation's norm computed here, as the unit's check computes it;
    the yaw judged first once the gravity check is done, ``P_JUDGE_FIRST``) and the message's bookings in
    ``slots`` (``counters.S_*``).

    Fewer, cheaper arguments (a numba call costs about 90 ns per array argument, 12 ns per scalar): the float
    state, the parameters, the omega walk, the results, the int state and the ring are views of one ``work``
    array (layout :data:`W_F`, :data:`W_P`, :data:`W_W`, :data:`W_O`, :data:`W_C`, :data:`W_RING`).

    - the variances (``ImuUnit._variance``): ``rate_var`` the message's rate variance, < 0 when it has none
      usable, ``cov8`` its orientation covariance's yaw entry; the configured ones where the message has none
      (counted in the slots as replaced; the first time flagged FIRST_REPLACED_*) or they are not to be used
      (``P_USE_MESSAGE``); ``out`` receives O_RATE_VAR and O_YAW_VAR;
    - the prediction to the message's stamp first when ``dt`` [s] > 0 (``ekf.predict`` with the core's q and
      ``P_MAX_STEP``, as ``EkfCore.predict``: the pipeline's common step, which it hands over,
      ``Pipeline._advance_dt``; a stale omega walk's hold was lapsed before it there, or in the run loop:
      ``omega_walk.hold_stale``);
    - the omega walk's hold the last joint-state message asked for (Arbitration rule 10,
      ``omega_walk.take_hold``), taken after the prediction and before the gyro's evidence;
    - the bookings: the NIS of the gyro, the arbitration's diagnostics and the omega walk's density as their
      slotted diagnostics, always; with the gyro used and nothing rare (no re-anchoring, no rest ended, room in
      the ring), the rest as ``ImuUnit._book`` books it: the health reports (``health.report_slots``: a
      sensor's first report flagged HEALTH_YAW / HEALTH_GYRO for ``Health.report``, a changed state
      *_STATE_CHANGED for its diagnostic), a held-back yaw counted as gated (the first time flagged
      FIRST_GATED_YAW), and GRAVITY when the yaw was judged after the gyro (the gravity check is not done) and
      the rate less the bias is quiet; anything else flagged BOOK (the caller books the message)."""
    f = work[W_F:W_F + NF]
    p = work[W_P:W_P + NP_]
    w = work[W_W:W_W + omega_walk.NW]
    out = work[W_O:W_O + NO]
    c = work[W_C:W_C + NC].view(np.int64)
    ring = work[W_RING:].reshape(-1, 2)
    code = 0
    use_message = p[P_USE_MESSAGE] != 0.0
    if rate_var < 0.0:
        if slots[S_REPLACED_GYRO] == 0.0:
            code = FIRST_REPLACED_GYRO
        slots[S_REPLACED_GYRO] += 1.0
        rate_var = p[P_GYRO_VAR]
    elif not use_message:
        rate_var = p[P_GYRO_VAR]
    usable = math.isfinite(cov8) and cov8 > 0.0
    if usable and use_message:
        yaw_var = cov8
    else:
        if not usable:
            if slots[S_REPLACED_ORIENTATION] == 0.0:
                code |= FIRST_REPLACED_ORIENTATION
            slots[S_REPLACED_ORIENTATION] += 1.0
        yaw_var = p[P_YAW_VAR]
    out[O_RATE_VAR] = rate_var
    out[O_YAW_VAR] = yaw_var
    if dt > 0.0:
        ekf.predict(x, P, dt, q, p[P_MAX_STEP], P[0:0])  # no Jacobian wanted (an empty view: no allocation)
    if p[P_OMEGA_WALK] != 0.0:  # the hold the tracks asked for (ImuUnit._omega_evidence, the same)
        take_hold(w, slots, stamp)
    norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    judge_first = p[P_JUDGE_FIRST] != 0.0
    code |= imu_step(x, P, q, ring, f, c, p, w, out, wx, wy, wz, rate_var, qx, qy, qz, qw, norm, yaw_var, stamp,
                     at_rest, judge_first)
    slots[S_NIS_GYRO] = out[O_NIS_GYRO]
    slots[S_INNOVATION_IMU_YAW] = out[O_Y]
    slots[S_SLOPE_IMU_YAW] = out[O_SLOPE_DEG]
    slots[S_LIMIT_IMU_YAW] = out[O_LIMIT_DEG]
    slots[S_CONSISTENT_IMU_YAW] = out[O_CONSISTENT]
    slots[S_NIS_IMU_YAW] = out[O_NIS_YAW]
    if code & OMEGA_CHANGED:
        slots[S_OMEGA_WALK] = math.sqrt(q[OMEGA])
    if out[O_OK_GYRO] == 0.0 or code & (RING_FULL | REALIGN | REST_ENDED):
        return code | BOOK
    if not judge_first and abs(out[O_RATE] - out[O_BIAS]) <= p[P_QUIET]:
        code |= GRAVITY
    ints = slots.view(np.int64)
    fused = (code & OUTCOME) == FUSED
    if fused:  # the reports in the unit's order (a sensor's first report and its diagnostics are the unit's)
        r = report_slots(slots, ints, S_HEALTH_IMU_YAW, stamp, True)
        if r == UNBOOKED:
            code |= HEALTH_YAW
        elif r == CHANGED:
            code |= YAW_STATE_CHANGED
    r = report_slots(slots, ints, S_HEALTH_GYRO, stamp, True)
    if r == UNBOOKED:
        code |= HEALTH_GYRO
    elif r == CHANGED:
        code |= GYRO_STATE_CHANGED
    if not fused:  # held back: counted as gated (ImuUnit._held_back)
        if slots[S_GATED_IMU_YAW] == 0.0:
            code |= FIRST_GATED_YAW
        slots[S_GATED_IMU_YAW] += 1.0
        r = report_slots(slots, ints, S_HEALTH_IMU_YAW, stamp, False)
        if r == UNBOOKED:
            code |= HEALTH_YAW
        elif r == CHANGED:
            code |= YAW_STATE_CHANGED
    return code


_COMPILED: dict[str, Callable[..., int]] = {}  # name -> the numba form, compiled (or loaded) once


def _sources() -> list[str]:
    """The sources compiled into this module's kernels (the state's indices, the omega walk, the prediction)."""
    from omnifuse.estimator import jit, models, state

    return [__file__, state.__file__, omega_walk.__file__, ekf.__file__, models.__file__, counters.__file__,
            health.__file__, jit.__file__]  # jit: stack_zeros' code


def _compiled(fn: Callable[..., int], backend: str) -> Callable[..., int]:
    """``fn`` compiled for ``backend`` "numba" (cached on disk; the cache checked against every source it
    calls), else ``fn`` itself."""
    if backend != "numba" or not NUMBA_AVAILABLE:
        return fn
    compiled = _COMPILED.get(fn.__name__)
    if compiled is None:
        invalidate_stale_cache(__file__, _sources())
        compiled = _COMPILED[fn.__name__] = njit(fn)
    return compiled


def imu_step_for(backend: str) -> Callable[..., int]:
    """:func:`imu_step` for ``backend`` (:func:`_compiled`). The other functions run plain where the unit calls
    them itself (rare messages: no compilation in the middle of a run)."""
    return _compiled(imu_step, backend)


def imu_apply_for(backend: str, *arrays: np.ndarray) -> Callable[..., int]:
    """:func:`imu_apply` for ``backend`` (:func:`_compiled`); compiled, for its one signature (the types
    ``ImuUnit.apply`` passes: C-contiguous float64 arrays, floats, an int stamp, a bool) and called through that
    compilation's own entry point, past the dispatcher's typing of its 17 arguments (about 250 ns per call).
    The entry point converts its scalars to the signature's types (a stamp beyond int64 raises OverflowError, a
    non-number TypeError, before the kernel runs; but a float stamp would be truncated and a numeric string
    converted, where the dispatcher compiles anew or refuses) and does not check the arrays' types: the caller
    passes its own C-contiguous float64 arrays, floats and the message's int stamp (``Pipeline.push`` admits int
    stamps only). ``arrays``, the arrays the caller will pass, are checked once here: any that is not C-contiguous
    float64 gets the dispatcher, which checks every call."""
    fn = _compiled(imu_apply, backend)
    if fn is imu_apply or not all(a.dtype == np.float64 and a.flags.c_contiguous for a in arrays):
        return fn
    entry = _ENTRY.get("imu_apply")
    if entry is None:
        from numba import types

        vec, mat, f64 = types.float64[::1], types.float64[:, ::1], types.float64
        sig = (vec, mat, vec, vec, f64, f64, f64, f64, f64, f64, f64, f64, f64, f64, types.int64, types.boolean, vec)
        fn.compile(sig)
        entry = _ENTRY["imu_apply"] = fn.overloads[sig].entry_point
    return entry


_ENTRY: dict[str, Callable[..., int]] = {}  # name -> the compiled kernel's entry point (imu_apply_for)
