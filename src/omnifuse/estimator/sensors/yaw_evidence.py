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
