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

A sensor's state may live in a block of a float array (``Health(..., slots=..., slotted=...)``, layout
:data:`H_*`; the int fields read through the array's int64 view) instead of a Python object: a compiled step
then books the reports itself (:func:`report_slots`, the same steps) and leaves a sensor's first report and a
changed state's diagnostic to :class:`Health`, which reads and writes the same block (:class:`SlotSensorHealth`). The
IMU's gyro and yaw are kept so (``counters.SLOT_HEALTH``), and with the compiled core the tracks' (:meth:`Health.slot`);
the summary is the same either way.
"""

from __future__ import annotations

import numpy as np

from omnifuse.estimator.jit import jitable

HEALTHY, DISTURBED, FAULTED = 0, 1, 2
STATES = ("healthy", "disturbed", "faulted")
SENSORS = ("tracks", "gyro", "imu_yaw", "wheel_odom")
# a sensor's block in a slot array: int64 fields (exists: reported once; since and bad_since with their "is set"
# flags; the state; the transitions; health_faulted_s [ns]), then the seconds per state (floats)
H_EXISTS, H_STATE, H_HAS_SINCE, H_SINCE, H_HAS_BAD, H_BAD_SINCE, H_TRANSITIONS, H_FAULTED_NS, H_SECONDS = range(9)
NH = H_SECONDS + 3
UNBOOKED = -1  # :func:`report_slots`: the sensor was never reported (Health.report books it)
CHANGED = 1    # :func:`report_slots`: the state changed (``health/<sensor>`` is for Health.state_changed)


class SensorHealth:
    """One sensor's state machine (see the module docstring)."""

    __slots__ = ("bad_since", "seconds", "since", "state", "transitions")

    def __init__(self) -> None:
        self.state = HEALTHY
        self.since: int | None = None      # stamp of the last report (time in the state accrues between reports)
        self.bad_since: int | None = None  # first stamp of the current unbroken run of non-ok reports
        self.seconds = [0.0, 0.0, 0.0]
        self.transitions = 0


class SlotSensorHealth:
    """:class:`SensorHealth` whose fields live in the block at ``o`` of a slot array (``f``, its int64 view
    ``i``): the same attributes, read and written through the block (``seconds`` is a view of it)."""

    __slots__ = ("_f", "_i", "_o")

    def __init__(self, f: np.ndarray, o: int, faulted_ns: int) -> None:
        self._f = f
        self._i = f.view(np.int64)
        self._o = o
        self._i[o:o + H_SECONDS] = 0
        self._f[o + H_SECONDS:o + NH] = 0.0
        self._i[o + H_FAULTED_NS] = faulted_ns
        self._i[o + H_EXISTS] = 1

    @property
    def state(self) -> int:
        return int(self._i[self._o + H_STATE])

    @state.setter
    def state(self, value: int) -> None:
        self._i[self._o + H_STATE] = value

    def _stamp(self, has: int) -> int | None:
        i = self._i
        return int(i[self._o + has + 1]) if i[self._o + has] else None

    def _set_stamp(self, has: int, value: int | None) -> None:
        i, o = self._i, self._o
        i[o + has] = 0 if value is None else 1
        if value is not None:
            i[o + has + 1] = value

    @property
    def since(self) -> int | None:
        return self._stamp(H_HAS_SINCE)

    @since.setter
    def since(self, value: int | None) -> None:
        self._set_stamp(H_HAS_SINCE, value)

    @property
    def bad_since(self) -> int | None:
        return self._stamp(H_HAS_BAD)

    @bad_since.setter
    def bad_since(self, value: int | None) -> None:
        self._set_stamp(H_HAS_BAD, value)

    @property
    def seconds(self) -> np.ndarray:
        return self._f[self._o + H_SECONDS:self._o + NH]

    @property
    def transitions(self) -> int:
        return int(self._i[self._o + H_TRANSITIONS])

    @transitions.setter
    def transitions(self, value: int) -> None:
        self._i[self._o + H_TRANSITIONS] = value


@jitable
def report_slots(f: np.ndarray, i: np.ndarray, o: int, stamp: int, ok: bool) -> int:
    """:meth:`Health.report` of the sensor in the block at ``o`` (``f``, its int64 view ``i``), the same steps:
    0, or :data:`CHANGED` when the state changed (its diagnostic for :meth:`Health.state_changed`), or
    :data:`UNBOOKED` (nothing touched) for a sensor never reported (:meth:`Health.report` books it)."""
    if i[o + H_EXISTS] == 0:
        return UNBOOKED
    state = i[o + H_STATE]
    has_since = i[o + H_HAS_SINCE] != 0
    since = i[o + H_SINCE]
    if has_since and stamp > since:
        f[o + H_SECONDS + state] += (stamp - since) * 1e-9
    i[o + H_SINCE] = stamp
    i[o + H_HAS_SINCE] = 1
    if ok:
        i[o + H_HAS_BAD] = 0
        new = HEALTHY
    else:
        if i[o + H_HAS_BAD] == 0 or stamp < i[o + H_BAD_SINCE]:
            i[o + H_BAD_SINCE] = stamp
            i[o + H_HAS_BAD] = 1
        new = FAULTED if stamp - i[o + H_BAD_SINCE] >= i[o + H_FAULTED_NS] else DISTURBED
    if new != state:
        i[o + H_STATE] = new
        i[o + H_TRANSITIONS] += 1
        return CHANGED
    return 0


class Health:
    """The health of every sensor; writes ``health/<sensor>`` into ``diagnostics``."""

    def __init__(self, diagnostics: dict[str, float], faulted_s: float, slots: np.ndarray | None = None,
                 slotted: dict[str, int] | None = None) -> None:
        self.diagnostics = diagnostics
        self._faulted_ns = round(faulted_s * 1e9)
        self.sensors: dict[str, SensorHealth | SlotSensorHealth] = {}
        self._names: dict[str, str] = {}
        self._slots = slots
        self._slotted = slotted if slots is not None and slotted else {}  # sensor -> its block in ``slots``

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
            o = self._slotted.get(sensor)
            h = self.sensors[sensor] = (SensorHealth() if o is None
                                        else SlotSensorHealth(self._slots, o, self._faulted_ns))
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

    def slot(self, sensor: str, o: int) -> None:
        """Keep ``sensor``'s state in the block at ``o`` of the slots from its first report on (a unit whose
        compiled step books its reports: ``counters.S_HEALTH_TRACKS``); before that report."""
        if self._slots is None or sensor in self.sensors:
            raise ValueError(f"health of {sensor!r}: no slots, or already reported")
        self._slotted = {**self._slotted, sensor: o}  # a copy: the mapping given may be shared

    def state_changed(self, sensor: str) -> None:
        """A compiled step changed the state of the (slotted) ``sensor`` (:func:`report_slots`): its diagnostic."""
        self.diagnostics[self._names[sensor]] = float(self.sensors[sensor].state)

    def restart(self) -> None:
        """A restarted clock: time in a state and unbroken runs start again."""
        for h in self.sensors.values():
            h.since = None
            h.bad_since = None

    def summary(self) -> dict[str, dict[str, object]]:
        """``summary()["health"]``: per sensor seen, its state, seconds per state and transitions."""
        return {name: {"state": STATES[h.state],
                       "seconds": {s: round(float(v), 6) for s, v in zip(STATES, h.seconds, strict=True)},
                       "transitions": h.transitions}
                for name, h in self.sensors.items()}
