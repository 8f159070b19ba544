"""The omega random walk's density measured from the gyro (covariance matching of its rate changes).

How much the yaw rate moves between two gyro readings decides how far the yaw may wander between them: a
skid-steer's abrupt yaw accelerations need a density of about 2 rad/s^2/sqrt(Hz), the smooth motion of a
turning body between readings at 100-200 Hz about 0.1, and no fixed value is both. The gyro shows which.
Two consecutive readings z = omega + b_g + n differ by the change of omega between them (the bias cancels)
and by their noise; for a random walk of density q::

    E[(z_k - z_{k-1})^2] = q dt_k + R_k + R_{k-1}        (dt_k: the time between the readings)

so over a window (``yaw_accel_noise_window_s``, 1 s: 100-200 readings, about 10 % scatter of the mean square,
shorter than a manoeuvre's phases) the density is::

    q_hat = sum_window ((z_k - z_{k-1})^2 - R_k - R_{k-1}) / sum_window dt_k,   bounded [floor, cap]

taken at once when it rises, and when it falls at most by :data:`RELEASE` per window (one quiet
window does not undo what a manoeuvre showed). The filter's own innovation y = z - (omega + b_g) is not used
for the window's estimate: the tracks' updates between two gyro readings take part of q dt out of its variance
S, so matching y^2 against S only moves q by that part per window (measured: a factor 2 per 1 s window on the
samples), and any error in the configured R would be taken for motion just the same.

An onset the density in use cannot explain (the innovation beyond the gyro's gate, y^2 > gate S on P^-) is
held until the next reading: the density is raised at once (to what judges that innovation at
:data:`ONSET_NIS`), but the reading itself is gated as any reading beyond the gate, and it stays out of the
window. The next reading decides. If it agrees with the held one (their difference within the gate of the
density before the onset: the rate changed and stayed), the onset is confirmed: both differences join the
window and the raised density stays, so the reading is judged on P^- grown by the raised density over one step
(about ONSET_NIS sigma): the gyro is never locked out by its own rate change, and at most one reading per onset
is gated. If not, the held reading was a lone outlier (a spike): the density goes back to its level before the
onset and the window takes the difference across the spike, so one bad reading neither gets fused nor inflates
the density for the windows after it. The raise goes into P only through the predictions (q[OMEGA]), which the
RTS smoother records, so the smoother predicts what the filter predicted.
Without a fresh gyro reading there is no evidence: the other units predict with the configured
``yaw_accel_noise_radps2_rthz`` (``Shared.omega_prior``).

The tracks hold the walk (Arbitration rule 10): two consecutive joint-state messages whose zero-rotation update
was applied with a fresh gyro bound omega's change between them (Var <= :data:`HOLD_FACTOR` sigma^2), so the
density in use is at most ``HOLD_FACTOR sigma^2 / dt`` (:func:`tracks_hold` asks, :func:`take_hold` takes it before
a gyro reading's evidence, :func:`in_use` applies it). A message that does not hold or an onset lifts it, and it
lapses before any prediction more than :data:`HOLD_FRESH_NS` after the message that set it (:func:`hold_stale`,
where the yaw walk's ``Shared.walk_stale`` runs), so a gap of silence is never predicted with it. The hold is off
the grid below (the RTS recording keeps a q per change, so one per hold taken, changed or lapsed).

The density in use is kept on a log grid (:data:`STEP` between levels, anchored at the floor): the
RTS smoother records each change (``Recording.qs``), so it changes only when it moves by that factor (to a
neighbouring level only beyond 3/4 of a step, so an estimate near a boundary does not flip it).

The walk's state and parameters are one float array (:data:`W_*` layout) and the functions below edit it in
place (pure arithmetic, no I/O): the IMU's compiled step (``imu_kernel.imu_step``) calls :func:`evidence`
inside the same call as its updates, the other paths call it plain; :class:`OmegaWalk` holds such an array.
"""

from __future__ import annotations

import math

import numpy as np

from omnifuse.estimator.counters import S_HAS_TRACKS_LAST, S_OMEGA_HOLD, S_OMEGA_WALK, S_TRACKS_LAST
from omnifuse.estimator.jit import jitable, jitable_as
from omnifuse.estimator.sensors.base import WALK_OFF_FRESH_NS
from omnifuse.estimator.state import GYRO_BIAS, OMEGA

STEP = math.sqrt(2.0)          # the grid of q (a factor 2^(1/4) in the density q^(1/2))
RELEASE = 0.5                  # q falls by at most this factor per window
HYSTERESIS = 0.75 * math.log(STEP)  # a neighbouring level is taken only beyond 3/4 of a step
ONSET_NIS = 9.0                # an onset beyond the gate is judged at 3 sigma of the raised density
_LOG_STEP = math.log(STEP)

# the array's layout: the window in progress, the previous reading, the level in use, then the parameters
W_T0, W_HAS_T0, W_EXCESS, W_DT, W_PREV, W_PREV_VAR, W_HAS_PREV, W_DENSITY2, W_LEVEL, W_ONSETS = range(10)
W_FLOOR2, W_CAP2, W_WINDOW, W_GATE = 10, 11, 12, 13  # [(rad/s^2)^2/s], [s], the gyro's gate (NIS, 0: none)
# the onset held until the next reading: held (1/0), its time [s], rate, variance, time since the reading before,
# and the level and density before it; then the count of held onsets the next reading did not confirm (spikes)
W_HELD, W_HELD_T, W_HELD_RATE, W_HELD_VAR, W_HELD_DT, W_HELD_LEVEL, W_HELD_DENSITY2, W_SPIKES = range(14, 22)
W_HOLD2 = 22  # the hold (Arbitration rule 10): the density in use is at most this while > 0
NW = 23
HOLD_FRESH_NS = WALK_OFF_FRESH_NS
"""A hold lapses once the joint-state message that set it is this old (the yaw walk's ``Shared.walk_stale``)."""
HOLD_FACTOR = 2.0
"""Var(omega_k - omega_(k-1)) <= 2 sigma^2 between two updates that each hold omega within sigma."""
DENSITY_CHANGED = 1  # :func:`evidence`'s result bit (it never edits P: an onset reaches P through the predictions)


def walk_array(floor2: float, cap2: float, window_s: float, gate_nis: float) -> np.ndarray:
    """A walk at the floor (the grid's anchor, and the density until a window or an onset says more)."""
    w = np.zeros(NW)
    w[W_FLOOR2] = floor2
    w[W_CAP2] = max(cap2, floor2)
    w[W_WINDOW] = window_s
    w[W_GATE] = gate_nis
    w[W_DENSITY2] = floor2
    return w


@jitable
def _value(w: np.ndarray, level: float) -> float:
    return min(max(w[W_FLOOR2] * STEP**level, w[W_FLOOR2]), w[W_CAP2])


@jitable
def in_use(w: np.ndarray) -> float:
    """The density in use: the measured one, at most the hold while there is one."""
    d = w[W_DENSITY2]
    h = w[W_HOLD2]
    return h if 0.0 < h < d else d


@jitable
def tracks_hold(slots: np.ndarray, stamp: int, held: bool, sigma2: float) -> None:
    """After a joint-state message at ``stamp`` [ns]: the hold it asks of the omega walk into the shared slots
    (``counters.S_OMEGA_HOLD``): ``HOLD_FACTOR sigma2 / dt`` (dt since the previous joint-state message, at most
    :data:`HOLD_FRESH_NS`) when ``held`` (its zero-rotation update, of omega variance ``sigma2``, was applied with a
    fresh gyro) and the previous message held too, else none; its stamp into ``counters.S_TRACKS_LAST``."""
    i = slots.view(np.int64)
    before = i[S_HAS_TRACKS_LAST]  # 0: none yet, 1: the message before did not hold, 2: it held omega too
    last = i[S_TRACKS_LAST]
    i[S_HAS_TRACKS_LAST] = 2 if held else 1
    i[S_TRACKS_LAST] = stamp
    # two consecutive updates bound the interval (a commanded rate sweeping through zero passes one message)
    if held and before == 2 and 0 < stamp - last <= HOLD_FRESH_NS:
        slots[S_OMEGA_HOLD] = HOLD_FACTOR * sigma2 / ((stamp - last) * 1e-9)
    else:
        slots[S_OMEGA_HOLD] = -1.0


@jitable
def take_hold(w: np.ndarray, slots: np.ndarray, stamp: int) -> None:
    """Before a gyro reading at ``stamp`` [ns] joins the walk: the hold the last joint-state message asked for
    (:func:`tracks_hold`), taken once; a hold whose message is older than :data:`HOLD_FRESH_NS` lapses (tracks
    that stop arriving hold nothing; :func:`hold_stale` lapsed a taken one already before this reading's
    prediction). While an onset is held (the gyro saw a rate change the next reading has not decided yet) a hold
    is not taken: the tracks' update that asked for it was judged against the gyro reading before the onset, and
    the onset lifted the hold (:func:`onset`)."""
    cmd = slots[S_OMEGA_HOLD]
    if cmd != 0.0:
        if w[W_HELD] == 0.0:
            w[W_HOLD2] = cmd if cmd > 0.0 else 0.0
        slots[S_OMEGA_HOLD] = 0.0
    if w[W_HOLD2] != 0.0:
        last = slots.view(np.int64)[S_TRACKS_LAST]
        if not 0 <= stamp - last <= HOLD_FRESH_NS:
            w[W_HOLD2] = 0.0


@jitable
def hold_stale(w: np.ndarray, slots: np.ndarray, q: np.ndarray, stamp: int) -> None:
    """Before a prediction to ``stamp`` [ns] (where ``Shared.walk_stale`` runs, in every path): a hold whose
    joint-state message is more than :data:`HOLD_FRESH_NS` before ``stamp`` (or after it: a restarted clock)
    lapses, and ``q[OMEGA]``, if it was the hold, goes back to the measured density (its diagnostic with it), so
    a gap of silence is never predicted with the hold (the reading after the gap comes too late to lapse it)."""
    if w[W_HOLD2] != 0.0:
        last = slots.view(np.int64)[S_TRACKS_LAST]
        if not 0 <= stamp - last <= HOLD_FRESH_NS:
            if q[OMEGA] == in_use(w) and q[OMEGA] != w[W_DENSITY2]:
                q[OMEGA] = w[W_DENSITY2]
                slots[S_OMEGA_WALK] = math.sqrt(q[OMEGA])
            w[W_HOLD2] = 0.0


@jitable
def _quantised(w: np.ndarray, q2: float) -> float:
    q2 = min(max(q2, w[W_FLOOR2]), w[W_CAP2])
    return float(math.floor(math.log(q2 / w[W_FLOOR2]) / _LOG_STEP + 0.5))


@jitable
def onset(w: np.ndarray, y: float, S: float, dt: float) -> float:
    """Before the update: the density to add over ``dt`` (0: none) so that a reading beyond the gate
    (y^2 > gate S) is judged at :data:`ONSET_NIS`; the density in use is raised to at least the sum, and a hold
    is lifted. The measured level never drops (rule 7: an onset only raises it): an onset beyond the hold but
    within the measured density keeps the measured one."""
    gate = w[W_GATE]
    if dt <= 0.0 or gate <= 0.0 or not y * y > gate * S:
        return 0.0
    density2 = in_use(w)
    cap2 = w[W_CAP2]
    q_new = min(density2 + (y * y / ONSET_NIS - S) / dt, cap2)
    add = q_new - density2
    if add <= 0.0:
        return 0.0
    level = _quantised(w, q_new)
    while _value(w, level) < q_new and _value(w, level) < cap2:
        level += 1.0
    level = max(level, w[W_LEVEL])  # judged against the hold (in_use), never below what the window measured
    w[W_LEVEL] = level
    w[W_DENSITY2] = _value(w, level)
    w[W_ONSETS] += 1.0
    w[W_HOLD2] = 0.0
    return add


@jitable
def add_reading(w: np.ndarray, t: float, rate: float, var: float, dt: float) -> bool:
    """A gyro reading at ``t`` [s] (``rate`` with variance ``var``, ``dt`` since the previous reading);
    True when the window ended and the density in use changed."""
    has_prev = w[W_HAS_PREV] != 0.0
    prev = w[W_PREV]
    prev_var = w[W_PREV_VAR]
    w[W_PREV] = rate
    w[W_PREV_VAR] = var
    w[W_HAS_PREV] = 1.0
    if w[W_HAS_T0] == 0.0 or t < w[W_T0]:
        w[W_T0] = t
        w[W_HAS_T0] = 1.0
        w[W_EXCESS] = 0.0
        w[W_DT] = 0.0
    if dt > 0.0 and has_prev:
        d = rate - prev
        w[W_EXCESS] += d * d - var - prev_var
        w[W_DT] += dt
    if t - w[W_T0] < w[W_WINDOW] or w[W_DT] <= 0.0:
        return False
    q_hat = w[W_EXCESS] / w[W_DT]
    w[W_T0] = t
    w[W_EXCESS] = 0.0
    w[W_DT] = 0.0
    density2 = w[W_DENSITY2]
    q_hat = max(q_hat, density2 * RELEASE)
    level = _quantised(w, q_hat)
    current = w[W_LEVEL]
    if level == current or (abs(level - current) == 1.0 and q_hat > w[W_FLOOR2] and q_hat < w[W_CAP2]
                            and abs(math.log(q_hat / density2)) < HYSTERESIS):
        return False  # within the hysteresis about the level in use: an estimate near a grid boundary
    w[W_LEVEL] = level
    new2 = _value(w, level)
    w[W_DENSITY2] = new2
    return new2 != density2


def _evidence_loops(x: np.ndarray, P: np.ndarray, q: np.ndarray, w: np.ndarray, dt: float, t: float, rate: float,
                    var: float) -> int:
    # :func:`evidence` as numba compiles it; uncompiled, every reading but the common one
    flags = 0
    if q[OMEGA] != in_use(w):  # the prior, while there was no gyro reading (Shared.omega_prior)
        q[OMEGA] = in_use(w)
        flags = DENSITY_CHANGED
    if w[W_HELD] != 0.0:
        w[W_HELD] = 0.0
        d = rate - w[W_HELD_RATE]
        if d * d <= w[W_GATE] * (var + w[W_HELD_VAR] + w[W_HELD_DENSITY2] * dt):
            # confirmed: the rate changed and stayed; the onset's difference joins the window before this one's
            if add_reading(w, w[W_HELD_T], w[W_HELD_RATE], w[W_HELD_VAR], w[W_HELD_DT]):
                q[OMEGA] = in_use(w)
                flags |= DENSITY_CHANGED
        else:
            # a lone outlier: the density as before it, and this reading's difference across it
            w[W_LEVEL] = w[W_HELD_LEVEL]
            w[W_DENSITY2] = w[W_HELD_DENSITY2]
            w[W_SPIKES] += 1.0
            if q[OMEGA] != in_use(w):
                q[OMEGA] = in_use(w)
                flags |= DENSITY_CHANGED
            dt += w[W_HELD_DT]
    else:
        y = rate - (x[OMEGA] + x[GYRO_BIAS])
        S = (P[OMEGA, OMEGA] + 2.0 * P[OMEGA, GYRO_BIAS] + P[GYRO_BIAS, GYRO_BIAS]) + var
        level, density2 = w[W_LEVEL], w[W_DENSITY2]
        if onset(w, y, S, dt) > 0.0:
            w[W_HELD] = 1.0
            w[W_HELD_T] = t
            w[W_HELD_RATE] = rate
            w[W_HELD_VAR] = var
            w[W_HELD_DT] = dt
            w[W_HELD_LEVEL] = level
            w[W_HELD_DENSITY2] = density2
            q[OMEGA] = in_use(w)
            return flags | DENSITY_CHANGED
    if add_reading(w, t, rate, var, dt):
        q[OMEGA] = in_use(w)
        flags |= DENSITY_CHANGED
    return flags


@jitable_as(_evidence_loops)
def evidence(x: np.ndarray, P: np.ndarray, q: np.ndarray, w: np.ndarray, dt: float, t: float, rate: float,
             var: float) -> int:
    """A gyro reading ``rate`` (variance ``var``) at ``t`` [s], ``dt`` after the previous one, before its update
    on the predicted x, P: the density in use set as ``q[OMEGA]`` (the other units' prior may be there); a held
    onset confirmed or undone by this reading; an onset beyond the gate raises the density and is held (the
    reading stays out of the window; the gate rejects it); else the reading joins the window (module docstring).
    P is not edited. Returns :data:`DENSITY_CHANGED` bits.

    Uncompiled, the common reading (no onset held nor beginning, the window neither starting nor ending) is
    judged on Python floats before anything is written (numpy's scalars cost more per operation), with the
    compiled form's arithmetic; any other reading runs the compiled form's code plain."""
    v = w.tolist()
    if v[W_HELD] != 0.0:
        return _evidence_loops(x, P, q, w, dt, t, rate, var)
    y = rate - (x.item(OMEGA) + x.item(GYRO_BIAS))
    S = (P.item(OMEGA, OMEGA) + 2.0 * P.item(OMEGA, GYRO_BIAS) + P.item(GYRO_BIAS, GYRO_BIAS)) + var
    gate = v[W_GATE]
    if not (dt <= 0.0 or gate <= 0.0 or not y * y > gate * S):  # an onset may begin (onset())
        return _evidence_loops(x, P, q, w, dt, t, rate, var)
    t0 = v[W_T0]
    if v[W_HAS_T0] == 0.0 or t < t0:  # a window starts (add_reading())
        return _evidence_loops(x, P, q, w, dt, t, rate, var)
    excess = v[W_EXCESS]
    dts = v[W_DT]
    if dt > 0.0 and v[W_HAS_PREV] != 0.0:
        d = rate - v[W_PREV]
        excess += d * d - var - v[W_PREV_VAR]
        dts += dt
    if not (t - t0 < v[W_WINDOW] or dts <= 0.0):  # the window ends
        return _evidence_loops(x, P, q, w, dt, t, rate, var)
    flags = 0
    density2 = v[W_DENSITY2]
    hold2 = v[W_HOLD2]
    if 0.0 < hold2 < density2:
        density2 = hold2
    if q.item(OMEGA) != density2:  # the prior, while there was no gyro reading (Shared.omega_prior)
        q[OMEGA] = density2
        flags = DENSITY_CHANGED
    w[W_EXCESS] = excess
    w[W_DT] = dts
    w[W_PREV] = rate
    w[W_PREV_VAR] = var
    w[W_HAS_PREV] = 1.0
    return flags


@jitable
def restart(w: np.ndarray) -> None:
    """A restarted clock: the window in progress, the previous reading and a held onset are of the old time
    base (the density stays: it describes the vehicle, not the clock)."""
    w[W_HAS_T0] = 0.0
    w[W_HAS_PREV] = 0.0
    w[W_HELD] = 0.0


class OmegaWalk:
    """A walk's array (:func:`walk_array`) with the functions as methods (the plain form)."""

    ONSET_NIS = ONSET_NIS

    def __init__(self, floor2: float, cap2: float, window_s: float, gate_nis: float) -> None:
        self.w = walk_array(floor2, cap2, window_s, gate_nis)

    def density2(self) -> float:
        """q in use (on the grid, within [floor, cap])."""
        return float(self.w[W_DENSITY2])

    @property
    def onsets(self) -> int:
        """Readings that raised the density at once."""
        return int(self.w[W_ONSETS])

    @property
    def spikes(self) -> int:
        """Held onsets that the next reading did not confirm (lone outliers: the density went back)."""
        return int(self.w[W_SPIKES])

    def onset(self, y: float, S: float, dt: float) -> float:
        """:func:`onset`."""
        return onset(self.w, y, S, dt)

    def add(self, t: float, rate: float, var: float, dt: float) -> bool:
        """:func:`add_reading`."""
        return add_reading(self.w, t, rate, var, dt)

    def restart(self) -> None:
        """:func:`restart`."""
        restart(self.w)
