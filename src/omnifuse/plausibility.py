"""Plausibility of a finished run: problems that make an estimate doubtful or meaningless, from its counts alone.

A run that "worked" can still be clearly wrong: the vehicle's track names match no joint of the log (the estimate
never moves), a topic is mistyped (no IMU at all), or almost all of a sensor's messages were rejected or gated;
or doubtful: most of the IMU's orientations were held back, so the yaw is the gyro's alone.
:func:`check_run` reads the pipeline's summary (``Pipeline.summary()``: ``received``, ``applied``, ``rejected``,
``gated``) and returns the problems; :func:`report_problems` prints each as one warning line. A problem is
``fatal`` when no velocity source was applied at all: then the estimate is meaningless and the command exits
:data:`EXIT_IMPLAUSIBLE` (its outputs are still written, for inspection).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

from omnifuse.text import printable

EXIT_IMPLAUSIBLE = 3
"""Exit code of replay and live when the estimate is meaningless (no velocity measurement was applied)."""
MOSTLY = 0.9
"""Share of a sensor's messages rejected (or gated) from which the sensor counts as unusable."""
MIN_MESSAGES = 10
"""Sensors with fewer messages are not judged by shares (a short run can reject its first few)."""
MOSTLY_HELD_BACK = 0.5
"""Share of the IMU's usable orientations held back (not fused) from which the yaw is reported as mostly the
gyro's. Lower than :data:`MOSTLY`: holding a yaw back is the arbitration working (a disturbance, docs/estimator.md),
so the estimate is not wrong, but a user relying on the IMU's yaw as the long-term reference should know that it
mostly was not; a disturbed stretch of a few minutes in a long run stays below it."""

_SENSOR_ROLE = {"joint_states": "joint_states", "imu_gyro": "imu", "imu_orientation": "imu", "imu": "imu",
                "wheel_odom": "wheel_odom"}
_GATE_ROLE = {"tracks": "joint_states", "gyro": "imu", "wheel_odom": "wheel_odom"}
_VELOCITY_ROLES = ("joint_states", "wheel_odom")


@dataclass(frozen=True)
class Problem:
    code: str       # stable identifier, e.g. "no_matching_joints"
    message: str    # one line for a person
    fatal: bool = False

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _total(value: Any) -> int:
    if isinstance(value, Mapping):
        return sum(_total(v) for v in value.values())
    return int(value) if isinstance(value, int | float) else 0


def check_run(pipeline: Mapping[str, Any], *, velocity_role: str, topics: Mapping[str, str],
              track_names: tuple[str, ...] = (), has_imu: bool = True,
              skipped: Mapping[str, str] | None = None) -> list[Problem]:
    """The problems of a run whose pipeline summary is ``pipeline``.

    ``velocity_role`` is the role the vehicle's velocity comes from (``joint_states`` for a tracked vehicle,
    ``wheel_odom`` for a twist source); ``topics`` maps roles to the topics read; ``skipped`` the log's channels
    not used (topic -> type), named in the hints."""
    received: Mapping[str, int] = pipeline.get("received") or {}
    applied: Mapping[str, int] = pipeline.get("applied") or {}
    rejected: Mapping[str, Any] = pipeline.get("rejected") or {}
    gated: Mapping[str, int] = pipeline.get("gated") or {}
    problems: list[Problem] = []

    def topic(role: str) -> str:
        return printable(topics.get(role, role))

    def hint(role_type: str) -> str:
        others = [t for t, ty in (skipped or {}).items() if ty.endswith(role_type)]
        return f" (the log has {', '.join(printable(t) for t in others[:3])}: --topic?)" if others else ""

    if received.get(velocity_role, 0) == 0:
        kind = "JointState" if velocity_role == "joint_states" else "Odometry"
        problems.append(Problem(f"no_{velocity_role}",
                                f"no messages on {topic(velocity_role)}: nothing measured the vehicle's "
                                f"motion{hint(kind)}"))
    if has_imu and received.get("imu", 0) == 0:
        problems.append(Problem("no_imu", f"no messages on {topic('imu')}: the estimate has no gyro or IMU "
                                          f"orientation{hint('Imu')}"))

    by_role: dict[str, dict[str, int]] = {}
    for sensor, reasons in rejected.items():
        role = _SENSOR_ROLE.get(sensor)
        if role is None:
            continue
        merged = by_role.setdefault(role, {})
        for reason, count in (reasons.items() if isinstance(reasons, Mapping) else [("rejected", reasons)]):
            merged[reason] = max(merged.get(reason, 0), _total(count))   # gyro and orientation: one message each
    for role, reasons in by_role.items():
        n = received.get(role, 0)
        lost = sum(reasons.values())
        if n < MIN_MESSAGES or lost < MOSTLY * n:
            continue
        main_reason = max(reasons, key=reasons.get)
        if role == "joint_states" and main_reason == "unknown_names":
            names = ", ".join(printable(t) for t in track_names[:6])
            problems.append(Problem("no_matching_joints",
                                    f"{reasons[main_reason]} of {n} messages on {topic(role)} name no joint of the "
                                    f"vehicle's tracks ({names}): wrong --vehicle, or the joints are named "
                                    "otherwise"))
        else:
            problems.append(Problem(f"{role}_rejected",
                                    f"{lost} of {n} messages on {topic(role)} rejected (mostly {main_reason})"))
    for gate, count in gated.items():
        role = _GATE_ROLE.get(gate)
        n = applied.get(role, 0) if role else 0
        if role and n >= MIN_MESSAGES and count >= MOSTLY * n:
            problems.append(Problem(f"{gate}_gated", f"{count} of {n} {gate} updates from {topic(role)} failed the "
                                                     "innovation gate: the measurements disagree with the model"))
    held = _total(gated.get("imu_yaw", 0))
    # the orientations that reached the arbitration, at most: every IMU message less those whose orientation was
    # rejected (messages without an orientation are not counted anywhere, so this over-counts, never under)
    usable = received.get("imu", 0) - _total(rejected.get("imu_orientation", {}))
    if usable >= MIN_MESSAGES and held > MOSTLY_HELD_BACK * usable:
        problems.append(Problem("imu_yaw_held_back",
                                f"{held} of {usable} IMU orientations on {topic('imu')} held back, not fused: they "
                                "disagreed with the gyro (a magnetic disturbance, or the IMU's own fusion "
                                "drifting), so the yaw is mostly the gyro's"))

    if sum(applied.get(role, 0) for role in _VELOCITY_ROLES) == 0:
        problems.append(Problem("no_velocity_applied",
                                "no velocity measurement was applied: the estimate is meaningless", fatal=True))
    return problems


def run_problems(pipeline: Mapping[str, Any], vehicle: Any, topics: Any,
                 skipped: Mapping[str, str] | None = None) -> list[Problem]:
    """:func:`check_run` for a run of ``vehicle`` (an omnifuse Vehicle) reading ``topics`` (config.Topics)."""
    velocity_role = "wheel_odom" if vehicle.is_twist_source else "joint_states"
    roles = {role: getattr(topics, role) for role in ("joint_states", "imu", "wheel_odom")}
    return check_run(pipeline, velocity_role=velocity_role, topics=roles, track_names=tuple(vehicle.track_names),
                     skipped=skipped)


def report_problems(problems: list[Problem]) -> int:
    """One warning line per problem on stderr; returns the exit code they call for (0 or EXIT_IMPLAUSIBLE)."""
    from omnifuse.text import warn

    for problem in problems:
        warn(problem.message)
    return EXIT_IMPLAUSIBLE if any(p.fatal for p in problems) else 0
