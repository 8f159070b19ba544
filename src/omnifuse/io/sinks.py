"""Sinks for :func:`omnifuse.runner.run`: estimates into an MCAP file, trajectories into memory for metrics."""

from __future__ import annotations

import math
import sys
from array import array
from typing import TYPE_CHECKING

from omnifuse.estimator import Estimate
from omnifuse.geometry import yaw_from_quat
from omnifuse.io.cdr import PlanarPoseEncoder, stamp_fields
from omnifuse.io.ros2_types import ODOMETRY, TF_MESSAGE
from omnifuse.messages import ROLE_GROUND_TRUTH, Message, NavSatFix, Odometry, TFMessage, TransformStamped

if TYPE_CHECKING:  # imported where used: a replay without -o or ground truth needs neither (start-up time)
    from omnifuse.io.mcap_writer import LogWriter, MessageGroup
    from omnifuse.metrics import Trajectory


def odometry_to_tf(odom: Odometry) -> TFMessage:
    """The /tf message of an odometry pose (``frame_id`` -> ``child_frame_id``)."""
    return TFMessage((TransformStamped(odom.stamp_ns, odom.frame_id, odom.child_frame_id, odom.position,
                                       odom.orientation),))


class McapSink:
    """Writes each estimate as ``nav_msgs/Odometry`` on ``estimate_topic`` and ``odom -> base_link`` on ``tf_topic``
    (None: no /tf).

    ``copy_roles`` maps input roles to the topics they are copied to (``--with-input``, and the ground truth so
    that ``omnifuse evaluate`` works on the output). ``close`` finishes the file, unless ``close_writer`` is
    False (then it only flushes, and the caller can write more after a run, e.g. the smoothed trajectory).

    The bytes are those of ``writer.write(topic, estimate.to_odometry())`` and of its :func:`odometry_to_tf`,
    packed directly from the estimate: both message records in one ``struct`` call
    (:class:`~omnifuse.io.cdr.PlanarPoseEncoder`'s layouts in a :class:`~omnifuse.io.mcap_writer.MessageGroup`;
    no message objects between). The channels are registered at the first estimate, as ``writer.write`` would.
    """

    def __init__(self, writer: LogWriter, estimate_topic: str = "/omnifuse/odom", tf_topic: str | None = "/tf",
                 copy_roles: dict[str, str] | None = None, close_writer: bool = True) -> None:
        self.writer = writer
        self.close_writer = close_writer
        self.estimate_topic = estimate_topic
        self.tf_topic = tf_topic
        self.copy_roles = copy_roles or {}
        self._encoder = PlanarPoseEncoder("odom", "base_link")  # Estimate.to_odometry's frames
        self._group: MessageGroup | None = None
        self.inputs_not_copied: dict[str, int] = {}  # topic -> inputs whose stamps MCAP cannot hold (on_input)
        from omnifuse.io.mcap_writer import MAX_LOG_TIME_NS  # a sink is built with a writer: the module is loaded

        self._max_log_time = MAX_LOG_TIME_NS

    @property
    def input_roles(self) -> frozenset[str] | None:
        """The roles whose inputs it copies (:func:`omnifuse.runner.run` hands it only those); None, i.e. every
        input, for a subclass that overrides ``on_input`` (live's recording sink)."""
        if type(self).on_input is not McapSink.on_input:
            return None
        return frozenset(self.copy_roles)

    def on_input(self, role: str, msg: Message) -> None:
        topic = self.copy_roles.get(role)
        if topic is not None:
            stamp = msg.stamp_ns
            if not isinstance(stamp, int) or not 0 <= stamp <= self._max_log_time:
                # a stamp MCAP cannot hold as a log time (the pipeline rejects it as bad_stamp): not copied,
                # counted and said at close, rather than stopping the replay
                self.inputs_not_copied[topic] = self.inputs_not_copied.get(topic, 0) + 1
                return
            self.writer.write(topic, msg)

    def _make_group(self) -> MessageGroup:
        encoder = self._encoder
        parts = [(self.estimate_topic, ODOMETRY, encoder.odometry_format)]
        if self.tf_topic is not None:
            parts.append((self.tf_topic, TF_MESSAGE, encoder.transform_format))
        self._group = self.writer.group(parts)
        return self._group

    def on_estimate(self, estimate: Estimate) -> None:
        group = self._group
        if group is None:
            group = self._make_group()
        stamp = int(estimate.stamp_ns)
        sec, nanosec = divmod(stamp, 1_000_000_000)
        if not -2147483648 <= sec <= 2147483647:
            sec, nanosec = stamp_fields(stamp)  # the error saying why
        x, y = estimate.x, estimate.y
        # geometry.quat_from_rpy(0, 0, yaw) term by term (cos 0 = 1, sin 0 = 0), so signed zeros come out the same
        half = estimate.yaw / 2
        cy, sy = math.cos(half), math.sin(half)
        qx, qy, qz, qw = 0.0 * cy - 0.0 * sy, 0.0 * cy + 0.0 * sy, 1.0 * sy - 0.0 * cy, 1.0 * cy + 0.0 * sy
        (vx, vy, omega), pose_covariance, twist_covariance = estimate.lists()  # one conversion to Python floats
        encoder = self._encoder
        odometry = (encoder.odometry_head, sec, nanosec, encoder.odometry_names, x, y, qx, qy, qz, qw,
                    *pose_covariance, vx, vy, omega, *twist_covariance)
        if self.tf_topic is None:
            group.write(stamp, odometry)
        else:
            group.write(stamp, odometry, (encoder.transform_head, sec, nanosec, encoder.transform_names, x, y,
                                          qx, qy, qz, qw))

    def close(self) -> None:
        for topic, count in self.inputs_not_copied.items():
            print(f"omnifuse: warning: {count} messages not copied to {topic}: stamps outside MCAP's log times "
                  f"(0 to 2^64 - 1 ns)", file=sys.stderr)
        if self.close_writer:
            self.writer.close()
        else:
            self.writer.flush()


class PoseRecorder:
    """Planar poses (stamp, x, y, yaw) in compact arrays: 32 bytes a pose."""

    def __init__(self) -> None:
        self.stamps = array("q")
        self.x = array("d")
        self.y = array("d")
        self.yaw = array("d")

    def add(self, stamp_ns: int, x: float, y: float, yaw: float) -> None:
        self.stamps.append(stamp_ns)
        self.x.append(x)
        self.y.append(y)
        self.yaw.append(yaw)

    def add_odometry(self, odom: Odometry) -> None:
        self.add(odom.stamp_ns, odom.position[0], odom.position[1], yaw_from_quat(odom.orientation))

    def __len__(self) -> int:
        return len(self.stamps)

    def final_pose(self) -> dict[str, float] | None:
        if not self.stamps:
            return None
        return {"x": self.x[-1], "y": self.y[-1], "yaw": self.yaw[-1]}

    def trajectory(self) -> Trajectory:
        from omnifuse.metrics import Trajectory

        return Trajectory.from_lists(self.stamps, self.x, self.y, self.yaw)


class TrajectorySink:
    """Keeps the estimated trajectory and the reference (where the log has one: Odometry or NavSatFix)."""

    input_roles = frozenset({ROLE_GROUND_TRUTH})  # omnifuse.runner.run hands it only these inputs

    def __init__(self) -> None:
        from omnifuse.truth import TruthRecorder

        self.estimate = PoseRecorder()
        self.truth = TruthRecorder()
        e = self.estimate  # the arrays' appends, looked up once: on_estimate runs per estimate
        self._append = (e.stamps.append, e.x.append, e.y.append, e.yaw.append)

    def on_input(self, role: str, msg: Message) -> None:
        if role == ROLE_GROUND_TRUTH and isinstance(msg, (Odometry, NavSatFix)):
            self.truth.add(msg)

    def on_estimate(self, estimate: Estimate) -> None:
        stamps, xs, ys, yaws = self._append  # PoseRecorder.add, inline
        stamps(estimate.stamp_ns)
        xs(estimate.x)
        ys(estimate.y)
        yaws(estimate.yaw)

    def close(self) -> None:
        pass
