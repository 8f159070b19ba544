"""How good a velocity source's yaw rate is, measured against the gyro (evidence, not fixed trust).

The disagreement between what a velocity source (the tracks) says the body's yaw rate is and what the
bias-corrected gyro says, d = omega_source - (gyro - b), is the source's error e plus the gyro's white noise n
(b's own error is slow and counts with e's mean). Over a window its statistics give the source's error
variance by covariance matching::

    mean, var = the exponentially weighted mean and variance of d over tau = ``yaw_evidence_tau_s``
    white     = max(0, var - sigma_g^2)                       the source's white error, the gyro's noise removed
    mu        = max(0, |mean| - 3 sqrt(var dt / (2 tau) + sigma_ref^2))   the persistent part: beyond 3 sigmas
                of the mean's own noise and of the reference's (b's) variance sigma_ref^2
    V         = white + mu^2 max(1, tau_c / dt)               tau_c = ``yaw_evidence_correlation_s``

A persistent error (a creep, a wrong rotation-slip factor) of size mu over a correlation time tau_c is worth
one sample per tau_c, not one per message (dt: the mean interval between samples, one per gyro reading), so
a creep costs like an unknown bias while white agreement earns weight. sigma_g^2 is the gyro's own white
noise, measured here too (:class:`GyroNoise`: half the mean squared difference of successive gyro readings
while the body is at rest), not taken from the configured value: a gyro quieter than configured would
otherwise make every source look exact. Pure arithmetic: no I/O, no filter state.

Both may keep their fields in a block of a float array instead of Python attributes (:class:`SlotYawRateEvidence`,
:class:`SlotGyroNoise`: the same methods on the block, layout :data:`EV_*`, :data:`GN_*`, the stamps through the
array's int64 view), where a compiled step updates them itself: :func:`evidence_add_slots` and
:func:`evidence_variance_slots` are :meth:`YawRateEvidence.add` and :meth:`YawRateEvidence.variance` on the block,
the same arithmetic in the same order (Python's ``max(a, b)`` and ``min(a, b)`` written out as the comparisons
they make, so that a NaN takes the same branch).

Why a threshold on the mean, not an unbiased estimate of mu^2. Write the window's mean as m = c + e, c the
source's persistent error, e ~ N(0, s^2) with s^2 = var dt / (2 tau) + sigma_ref^2. The unbiased (covariance
matching) estimate max(0, m^2 - s^2) is also the empirical-Bayes posterior mean of c^2 (a prior c ~ N(0,
sigma_c^2) with sigma_c^2 fitted to m by maximum likelihood). Without any creep it is positive in 32 % of the
windows (P(chi^2_1 > 1)), and each such window, weighed by tau_c / dt (1000 at 100 Hz), takes the source's
"no rotation" away for a window: where nothing else holds the gyro bias (no rests) the gyro then drifts.
The 3-sigma threshold fires in 0.27 % of the windows without creep, at the price of counting a creep only
beyond 3 sigma: one window cannot tell a smaller creep from the bias's own walk (in the hinged-roller model
the bias walks about 2.8e-4 rad/s over one 8 s leg, its creep is about 4e-4). Measured on the tuning seeds,
samples, synthetic runs and the Jackal log (docs/estimator.md, "The hinged square's yaw"), 36 logs: the
unbiased estimate changed the geometric mean of the EKF's ATE by x1.014 and of its yaw RMSE by x1.001, single
logs from x0.38 to x1.82; a prior fitted over all of a run's windows (empirical Bayes across windows) by
x1.044 and x1.050. So the threshold stays.
"""

from __future__ import annotations

import math

import numpy as np

from omnifuse.estimator.jit import jitable
from omnifuse.estimator.state import DIM_X

SIGNIFICANCE = 3.0  # a mean counts as persistent beyond this many sigmas of its own noise and the reference's
_READY = 0.1  # the window counts once this much of its weight is filled (about 0.1 tau of samples: ~100)


class YawRateEvidence:
    """Running (exponentially weighted) statistics of the disagreement d [rad/s] of one source's yaw rate."""

    __slots__ = ("_rate", "_t", "correlation_s", "dt_s", "mean", "second", "weight")

    def __init__(self, tau_s: float, correlation_s: float) -> None:
        self._rate = 1.0 / tau_s
        self.correlation_s = correlation_s
        self._t: int | None = None
        self.mean = 0.0      # weighted sums, divided by weight when read (an unbiased start)
        self.second = 0.0
        self.weight = 0.0
        self.dt_s = 0.01     # the mean interval between samples [s]

    def pause(self) -> None:
        """The next sample starts a new stretch (the time in between is not averaged over); values stay."""
        self._t = None

    def add(self, stamp: int, d: float, max_gap_ns: int) -> None:
        """One disagreement sample of the gyro reading taken at ``stamp`` [ns] (the same reading twice is
        skipped). After a gap longer than ``max_gap_ns`` the sample starts a new stretch: one sample after a
        long gap would otherwise weigh as the whole window."""
        t = self._t
        if t is not None and stamp <= t:
            return
        self._t = stamp
        if t is None or stamp - t > max_gap_ns:
            return
        dt = (stamp - t) * 1e-9
        a = 1.0 - math.exp(-dt * self._rate)
        self.mean += a * (d - self.mean)
        self.second += a * (d * d - self.second)
        self.weight += a * (1.0 - self.weight)
        self.dt_s += min(a, 0.1) * (dt - self.dt_s)

    @property
    def ready(self) -> bool:
        return self.weight >= _READY

    def moments(self) -> tuple[float, float]:
        """(mean, variance) of d over the window."""
        w = max(self.weight, 1e-12)
        mean = self.mean / w
        return mean, max(0.0, self.second / w - mean * mean)

    def variance(self, gyro_var: float, reference_var: float = 0.0) -> float:
        """V [(rad/s)^2]: the source's error variance per sample (module docstring); ``reference_var``: the
        variance of the bias d is taken against (a mean within its noise is no evidence)."""
        mean, var = self.moments()
        white = max(0.0, var - gyro_var)
        dt = self.dt_s
        mu = max(0.0, abs(mean) - SIGNIFICANCE * math.sqrt(var * dt * 0.5 * self._rate + reference_var))
        return white + mu * mu * max(1.0, self.correlation_s / dt)


class GyroNoise:
    """The gyro's white-noise variance [(rad/s)^2], from successive readings while the body is at rest (its
    tracks still: driving straight, the body's own fast yaw would count as the gyro's noise):
    Var(g_n - g_{n-1}) = 2 sigma_g^2 for white noise on a steady rate."""

    __slots__ = ("_last", "_rate", "_t", "second", "weight")

    def __init__(self, tau_s: float) -> None:
        self._rate = 1.0 / tau_s
        self._t: int | None = None
        self._last = 0.0
        self.second = 0.0
        self.weight = 0.0

    def add(self, stamp: int, rate: float, max_gap_ns: int) -> None:
        """A gyro reading taken at ``stamp`` [ns] (the same reading twice is skipped)."""
        t = self._t
        if t is not None and stamp <= t:
            return
        last = self._last
        self._t, self._last = stamp, rate
        if t is None or stamp - t > max_gap_ns:
            return
        diff = rate - last
        a = 1.0 - math.exp(-(stamp - t) * 1e-9 * self._rate)
        self.second += a * (0.5 * diff * diff - self.second)
        self.weight += a * (1.0 - self.weight)

    def pause(self) -> None:
        """The body may turn (or the clock restarted): the next reading starts a new pair."""
        self._t = None

    def variance(self, fallback: float) -> float:
        """The measured variance, or ``fallback`` until the window is filled."""
        return self.second / self.weight if self.weight >= _READY else fallback


# A block of a slot array (``counters.S_REST``, the at-rest unit's): the evidence's fields, the gyro noise's, then
# the at-rest unit's own (``sensors.at_rest``: b_rest, its variance and age, the count of zero-rotation updates,
# the zero-rotation constants, H of z = omega). Int64 fields (a stamp and its "is set" flag) through the int64 view.
EV_HAS_T, EV_T, EV_MEAN, EV_SECOND, EV_WEIGHT, EV_DT, EV_RATE, EV_CORRELATION = range(8)
GN_HAS_T, GN_T, GN_LAST, GN_SECOND, GN_WEIGHT, GN_RATE = range(8, 14)
REST_FIELDS = 14
# the at-rest unit's fields in its block (after the evidence's and the gyro noise's):
# b_rest (set: 1/0, the value), its variance, its stamp (set: 1/0, the stamp; None after a restarted clock), the
# latest stamp, the count of zero-rotation updates; the constants: the floor's variance, the configured gyro
# variance, the sigma before the window fills, the zero-rotation gate (NIS), sigma_gyro^2, the exponent 2.0 (a
# value the compiler cannot see, so that sigma ** 2 is the C library's pow as in Python, not sigma * sigma: the
# two differ in the last bit for about 1 in 1200 numbers); then H of z = omega (DIM_X) and scratch for z, R, y
(AR_HAS_BIAS, AR_BIAS, AR_VAR, AR_HAS_NS, AR_NS, AR_LAST, AR_UPDATES, AR_FLOOR2, AR_GYRO_VAR, AR_UNKNOWN_SIGMA,
 AR_GATE, AR_GYRO_SIGMA2, AR_TWO) = range(REST_FIELDS, REST_FIELDS + 13)
AR_H = AR_TWO + 1
AR_Z = AR_H + DIM_X
AR_R = AR_Z + 1
AR_Y = AR_R + 1
# the zero-velocity update's: the count of applied updates, its gate (NIS), its sigma_omega^2 (as Python's
# ``sigma ** 2``, computed there), H (3 x DIM_X), R (3 x 3), and scratch for z, y (3 each)
AR_ZV_UPDATES, AR_ZV_GATE, AR_ZV_SIGMA2 = AR_Y + 1, AR_Y + 2, AR_Y + 3
AR_ZV_H = AR_ZV_SIGMA2 + 1
AR_ZV_R = AR_ZV_H + 3 * DIM_X
AR_ZV_Z = AR_ZV_R + 9
AR_ZV_Y = AR_ZV_Z + 3
NREST = AR_ZV_Y + 3
"""The block's length (``counters.S_REST`` reserves it)."""


def _float_field(k: int) -> property:
    """A float attribute kept at offset ``k`` of the object's block (``_f``, ``_o``)."""

    def get(self: _Slotted) -> float:
        return self._f.item(self._o + k)  # type: ignore[no-any-return]

    def put(self: _Slotted, value: float) -> None:
        self._f[self._o + k] = value

    return property(get, put)


def _stamp_field(has: int) -> property:
    """An ``int | None`` attribute kept at offsets ``has`` (set: 1/0) and ``has + 1`` (the int) of the block."""

    def get(self: _Slotted) -> int | None:
        i, o = self._i, self._o
        return i.item(o + has + 1) if i.item(o + has) else None  # type: ignore[no-any-return]

    def put(self: _Slotted, value: int | None) -> None:
        i, o = self._i, self._o
        if value is None:
            i[o + has] = 0
        else:
            i[o + has] = 1
            i[o + has + 1] = value

    return property(get, put)


class _Slotted:
    """The block an object's fields live in: ``f`` (float64), its int64 view, offset ``o``."""

    __slots__ = ()
    _f: np.ndarray
    _i: np.ndarray
    _o: int


class SlotYawRateEvidence(YawRateEvidence):
    """:class:`YawRateEvidence` whose fields live in the block at ``o`` of ``f`` (:data:`EV_*`)."""

    __slots__ = ("_f", "_i", "_o")

    def __init__(self, f: np.ndarray, o: int, tau_s: float, correlation_s: float) -> None:
        self._f = f
        self._i = f.view(np.int64)
        self._o = o
        super().__init__(tau_s, correlation_s)

    _t = _stamp_field(EV_HAS_T)
    mean = _float_field(EV_MEAN)
    second = _float_field(EV_SECOND)
    weight = _float_field(EV_WEIGHT)
    dt_s = _float_field(EV_DT)
    _rate = _float_field(EV_RATE)
    correlation_s = _float_field(EV_CORRELATION)


class SlotGyroNoise(GyroNoise):
    """:class:`GyroNoise` whose fields live in the block at ``o`` of ``f`` (:data:`GN_*`)."""

    __slots__ = ("_f", "_i", "_o")

    def __init__(self, f: np.ndarray, o: int, tau_s: float) -> None:
        self._f = f
        self._i = f.view(np.int64)
        self._o = o
        super().__init__(tau_s)

    _t = _stamp_field(GN_HAS_T)
    _last = _float_field(GN_LAST)
    second = _float_field(GN_SECOND)
    weight = _float_field(GN_WEIGHT)
    _rate = _float_field(GN_RATE)


@jitable
def evidence_add_slots(f: np.ndarray, i: np.ndarray, o: int, stamp: int, d: float, max_gap_ns: int) -> None:
    """:meth:`YawRateEvidence.add` of the evidence in the block at ``o`` (``f``, its int64 view ``i``)."""
    has_t = i[o + EV_HAS_T] != 0
    t = i[o + EV_T]
    if has_t and stamp <= t:
        return
    i[o + EV_HAS_T] = 1
    i[o + EV_T] = stamp
    if not has_t or stamp - t > max_gap_ns:
        return
    dt = (stamp - t) * 1e-9
    a = 1.0 - math.exp(-dt * f[o + EV_RATE])
    f[o + EV_MEAN] += a * (d - f[o + EV_MEAN])
    f[o + EV_SECOND] += a * (d * d - f[o + EV_SECOND])
    f[o + EV_WEIGHT] += a * (1.0 - f[o + EV_WEIGHT])
    f[o + EV_DT] += (0.1 if a > 0.1 else a) * (dt - f[o + EV_DT])


@jitable
def evidence_ready_slots(f: np.ndarray, o: int) -> bool:
    """:attr:`YawRateEvidence.ready` of the evidence in the block at ``o``."""
    return f[o + EV_WEIGHT] >= _READY


@jitable
def evidence_mean_slots(f: np.ndarray, o: int) -> float:
    """The mean of :meth:`YawRateEvidence.moments` of the evidence in the block at ``o``."""
    w = f[o + EV_WEIGHT]
    w = 1e-12 if w < 1e-12 else w
    return f[o + EV_MEAN] / w


@jitable
def evidence_variance_slots(f: np.ndarray, o: int, gyro_var: float, reference_var: float) -> float:
    """:meth:`YawRateEvidence.variance` of the evidence in the block at ``o``."""
    w = f[o + EV_WEIGHT]
    w = 1e-12 if w < 1e-12 else w
    mean = f[o + EV_MEAN] / w
    var = f[o + EV_SECOND] / w - mean * mean
    var = var if var > 0.0 else 0.0
    white = var - gyro_var
    white = white if white > 0.0 else 0.0
    dt = f[o + EV_DT]
    mu = abs(mean) - SIGNIFICANCE * math.sqrt(var * dt * 0.5 * f[o + EV_RATE] + reference_var)
    mu = mu if mu > 0.0 else 0.0
    m = f[o + EV_CORRELATION] / dt
    return white + mu * mu * (m if m > 1.0 else 1.0)


@jitable
def gyro_noise_variance_slots(f: np.ndarray, o: int, fallback: float) -> float:
    """:meth:`GyroNoise.variance` of the gyro noise in the block at ``o``."""
    w = f[o + GN_WEIGHT]
    return f[o + GN_SECOND] / w if w >= _READY else fallback


@jitable
def gyro_noise_add_slots(f: np.ndarray, i: np.ndarray, o: int, stamp: int, rate: float, max_gap_ns: int) -> None:
    """:meth:`GyroNoise.add` of the gyro noise in the block at ``o`` (``f``, its int64 view ``i``)."""
    has_t = i[o + GN_HAS_T] != 0
    t = i[o + GN_T]
    if has_t and stamp <= t:
        return
    last = f[o + GN_LAST]
    i[o + GN_HAS_T] = 1
    i[o + GN_T] = stamp
    f[o + GN_LAST] = rate
    if not has_t or stamp - t > max_gap_ns:
        return
    diff = rate - last
    a = 1.0 - math.exp(-(stamp - t) * 1e-9 * f[o + GN_RATE])
    f[o + GN_SECOND] += a * (0.5 * diff * diff - f[o + GN_SECOND])
    f[o + GN_WEIGHT] += a * (1.0 - f[o + GN_WEIGHT])
