"""Sensor health: per sensor "healthy" | "disturbed" | "faulted", from the evidence its unit already weighs.

A unit reports each measurement's outcome (:meth:`Health.report`): ``ok`` (used with its nominal trust),
``disturbed`` (used with inflated noise, or held back because it disagrees with the other sensors right now) or
``rejected`` (gated). A sensor is

- **healthy** while its measurements are used as they are;
- **disturbed** while they are down-weighted or held back (a magnetic disturbance ramping in, tracks slipping,
  a twist source whose rotation disagrees with the gyro);
- **faulted** once it has been rejected or disturbed for ``health_faulted_s`` without a break.

No state is final: the next measurement used as it is makes the sensor healthy again (the units re-examine
every measurement; the IMU yaw re-anchors after ``imu_yaw_realign_s``, see :mod:`.sensors.imu`). The state is in
the diagnostics as ``health/<sensor>`` (0 healthy, 1 disturbed, 2 faulted) and in ``summary()["health"]``:
per sensor its state, the seconds spent in each state (measurement time) and the number of transitions.
"""

from __future__ import annotations

HEALTHY, DISTURBED, FAULTED = 0, 1, 2
STATES = ("healthy", "disturbed", "faulted")
SENSORS = ("tracks", "gyro", "imu_yaw", "wheel_odom")


class SensorHealth:
    """One sensor's state machine (see the module docstring)."""

    __slots__ = ("bad_since", "seconds", "since", "state", "transitions")

    def __init__(self) -> None:
        self.state = HEALTHY
        self.since: int | None = None      # stamp of the last report (time in the state accrues between reports)
        self.bad_since: int | None = None  # first stamp of the current unbroken run of non-ok reports
        self.seconds = [0.0, 0.0, 0.0]
        self.transitions = 0


class Health:
    """The health of every sensor; writes ``health/<sensor>`` into ``diagnostics``."""

    def __init__(self, diagnostics: dict[str, float], faulted_s: float) -> None:
        self.diagnostics = diagnostics
        self._faulted_ns = round(faulted_s * 1e9)
        self.sensors: dict[str, SensorHealth] = {}
        self._names: dict[str, str] = {}

    def report(self, sensor: str, stamp: int, ok: bool) -> int:
        """One measurement of ``sensor`` at ``stamp``: used as it is (``ok``), or down-weighted, held back or
        gated (not ``ok``); returns the new state."""
        h = self.sensors.get(sensor)
        if ok and h is not None and h.state == HEALTHY:
            since = h.since
            if since is not None and stamp >= since:
                h.seconds[HEALTHY] += (stamp - since) * 1e-9  # the common case, kept short
                h.since = stamp
                return HEALTHY
        if h is None:
            h = self.sensors[sensor] = SensorHealth()
            self._names[sensor] = "health/" + sensor
        if h.since is not None and stamp > h.since:
            h.seconds[h.state] += (stamp - h.since) * 1e-9
        h.since = stamp
        if ok:
            h.bad_since = None
            state = HEALTHY
        else:
            if h.bad_since is None or stamp < h.bad_since:
                h.bad_since = stamp
            state = FAULTED if stamp - h.bad_since >= self._faulted_ns else DISTURBED
        if state != h.state:
            h.state = state
            h.transitions += 1
            self.diagnostics[self._names[sensor]] = float(state)
        elif self._names[sensor] not in self.diagnostics:
            self.diagnostics[self._names[sensor]] = float(state)
        return state

    def restart(self) -> None:
        """A restarted clock: time in a state and unbroken runs start again."""
        for h in self.sensors.values():
            h.since = None
            h.bad_since = None

    def summary(self) -> dict[str, dict[str, object]]:
        """``summary()["health"]``: per sensor seen, its state, seconds per state and transitions."""
        return {name: {"state": STATES[h.state],
                       "seconds": {s: round(v, 6) for s, v in zip(STATES, h.seconds, strict=True)},
                       "transitions": h.transitions}
                for name, h in self.sensors.items()}
