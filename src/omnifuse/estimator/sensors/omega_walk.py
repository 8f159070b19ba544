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

taken at once when it rises, and when it falls at most by :attr:`OmegaWalk.RELEASE` per window (one quiet
window does not undo what a manoeuvre showed). The filter's own innovation y = z - (omega + b_g) is not used
for the window's estimate: the tracks' updates between two gyro readings take part of q dt out of its variance
S, so matching y^2 against S only moves q by that part per window (measured: a factor 2 per 1 s window on the
samples), and any error in the configured R would be taken for motion just the same.

An onset the density in use cannot explain (the innovation beyond the gyro's gate, y^2 > gate S on P^-) raises
it at once, before the update, so that the reading is judged on P^- with the raised density (y^2 =
:attr:`OmegaWalk.ONSET_NIS` S): the gyro is never locked out by its own rate change. The raise is the process
noise that density adds over dt (q dt on omega, q dt^2 / 2 with the yaw, q dt^3 / 3 on the yaw;
``state.process_noise`` of the yaw-omega chain), so it does not depend on how often the filter predicts.
Without a fresh gyro reading there is no evidence: the other units predict with the configured
``yaw_accel_noise_radps2_rthz`` (``Shared.omega_prior``).

The density in use is kept on a log grid (:attr:`OmegaWalk.STEP` between levels, anchored at the floor): the
RTS smoother records each change (``Recording.qs``), so it changes only when it moves by that factor (to a
neighbouring level only beyond 3/4 of a step, so an estimate near a boundary does not flip it). Pure
arithmetic, no I/O.
"""

from __future__ import annotations

import math


class OmegaWalk:
    """q_omega [(rad/s^2)^2/s] from the gyro's readings; :meth:`density2` is the value in use (the floor
    until a window or an onset says more)."""

    STEP = math.sqrt(2.0)  # the grid of q (a factor 2^(1/4) in the density q^(1/2))
    RELEASE = 0.5          # q falls by at most this factor per window
    HYSTERESIS = 0.75 * math.log(STEP)  # a neighbouring level is taken only beyond 3/4 of a step
    ONSET_NIS = 9.0        # an onset beyond the gate is judged at 3 sigma of the raised density

    def __init__(self, floor2: float, cap2: float, window_s: float, gate_nis: float) -> None:
        self.floor2 = floor2
        self.cap2 = max(cap2, floor2)
        self.window_s = window_s
        self.gate_nis = gate_nis
        self.start2 = floor2  # the grid's anchor, and the density until evidence (an onset raises it at once)
        self._level = 0
        self._density2 = self.start2
        self._t0: float | None = None
        self._excess = 0.0  # sum of (z_k - z_{k-1})^2 - R_k - R_{k-1} over the window
        self._dt = 0.0      # sum of dt
        self.onsets = 0     # readings that raised the density at once
        self._prev: float | None = None  # the previous reading and its variance
        self._prev_var = 0.0

    def density2(self) -> float:
        """q in use (on the grid, within [floor, cap])."""
        return self._density2

    def _quantised(self, q2: float) -> int:
        q2 = min(max(q2, self.floor2), self.cap2)
        return round(math.log(q2 / self.start2) / math.log(self.STEP))

    def _value(self, level: int) -> float:
        return min(max(self.start2 * self.STEP**level, self.floor2), self.cap2)

    def onset(self, y: float, S: float, dt: float) -> float:
        """Before the update: the density to add over ``dt`` (0: none) so that a reading beyond the gate
        (y^2 > gate S) is judged at :attr:`ONSET_NIS`; the density in use is raised to at least the sum."""
        if dt <= 0.0 or self.gate_nis <= 0.0 or not y * y > self.gate_nis * S:
            return 0.0
        add = (y * y / self.ONSET_NIS - S) / dt
        q_new = min(self._density2 + add, self.cap2)
        add = q_new - self._density2
        if add <= 0.0:
            return 0.0
        level = self._quantised(q_new)
        while self._value(level) < q_new and self._value(level) < self.cap2:
            level += 1
        self._level = level
        self._density2 = self._value(level)
        self.onsets += 1
        return add

    def add(self, t: float, rate: float, var: float, dt: float) -> bool:
        """A gyro reading at ``t`` [s] (``rate`` with variance ``var``, ``dt`` since the previous reading);
        True when the window ended and the density in use changed."""
        prev, prev_var = self._prev, self._prev_var
        self._prev, self._prev_var = rate, var
        if self._t0 is None or t < self._t0:
            self._t0 = t
            self._excess = 0.0
            self._dt = 0.0
        if dt > 0.0 and prev is not None:
            d = rate - prev
            self._excess += d * d - var - prev_var
            self._dt += dt
        if t - self._t0 < self.window_s or self._dt <= 0.0:
            return False
        q_hat = self._excess / self._dt
        self._t0 = t
        self._excess = 0.0
        self._dt = 0.0
        q_hat = max(q_hat, self._density2 * self.RELEASE)
        level = self._quantised(q_hat)
        if level == self._level or (abs(level - self._level) == 1 and q_hat > self.floor2 and q_hat < self.cap2
                                    and abs(math.log(q_hat / self._density2)) < self.HYSTERESIS):
            return False  # within the hysteresis about the level in use: an estimate near a grid boundary
        self._level = level
        density2 = self._value(level)
        changed = density2 != self._density2
        self._density2 = density2
        return changed

    def restart(self) -> None:
        """A restarted clock: the window in progress is of the old time base."""
        self._t0 = None
        self._prev = None
