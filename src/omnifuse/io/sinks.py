"""Sinks for :func:`omnifuse.runner.run`: estimates into an MCAP file, trajectories into memory for metrics."""

from __future__ import annotations

from array import array
from typing import TYPE_CHECKING

from omnifuse.estimator import Estimate
from omnifuse.geometry import quat_from_rpy, yaw_from_quat
from omnifuse.io.cdr import PlanarPoseEncoder
from omnifuse.io.ros2_types import ODOMETRY, TF_MESSAGE
from omnifuse.messages import ROLE_GROUND_TRUTH, Message, NavSatFix, Odometry, TFMessage, TransformStamped

if TYPE_CHECKING:  # imported where used: a replay without -o or ground truth needs neither (start-up time)
    from omnifuse.io.mcap_writer import LogWriter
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
    packed directly from the estimate (:class:`~omnifuse.io.cdr.PlanarPoseEncoder`: no message objects between).
    """

    def __init__(self, writer: LogWriter, estimate_topic: str = "/omnifuse/odom", tf_topic: str | None = "/tf",
                 copy_roles: dict[str, str] | None = None, close_writer: bool = True) -> None:
        self.writer = writer
        self.close_writer = close_writer
        self.estimate_topic = estimate_topic
        self.tf_topic = tf_topic
        self.copy_roles = copy_roles or {}
        self._encoder = PlanarPoseEncoder("odom", "base_link")  # Estimate.to_odometry's frames

    def on_input(self, role: str, msg: Message) -> None:
        topic = self.copy_roles.get(role)
        if topic is not None:
            self.writer.write(topic, msg)

    def on_estimate(self, estimate: Estimate) -> None:
        stamp, x, y = estimate.stamp_ns, estimate.x, estimate.y
        orientation = quat_from_rpy(0.0, 0.0, estimate.yaw)
        encoder = self._encoder
        self.writer.write_raw(self.estimate_topic, ODOMETRY, encoder.odometry(
            stamp, x, y, orientation, estimate.pose_covariance.ravel().tolist(), estimate.twist.tolist(),
            estimate.twist_covariance.ravel().tolist()), stamp)
        if self.tf_topic is not None:
            self.writer.write_raw(self.tf_topic, TF_MESSAGE, encoder.transform(stamp, x, y, orientation), stamp)

    def close(self) -> None:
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
