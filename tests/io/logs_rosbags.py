"""Independent construction of rosbags message objects from omnifuse dataclasses (for byte-level comparisons)."""

from __future__ import annotations

import numpy as np
from rosbags.typesys import Stores, get_typestore

from omnifuse.messages import Imu, JointState, Message, NavSatFix, NavSatStatus, Odometry, TFMessage

TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
T = TYPESTORE.types


def _header(stamp_ns: int, frame_id: str):
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
                                    frame_id=frame_id)


def _vec(v):
    return T["geometry_msgs/msg/Vector3"](x=v[0], y=v[1], z=v[2])


def _quat(q):
    return T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])


def to_rosbags(msg: Message):
    if isinstance(msg, Imu):
        return T["sensor_msgs/msg/Imu"](
            header=_header(msg.stamp_ns, msg.frame_id), orientation=_quat(msg.orientation),
            orientation_covariance=np.array(msg.orientation_covariance), angular_velocity=_vec(msg.angular_velocity),
            angular_velocity_covariance=np.array(msg.angular_velocity_covariance),
            linear_acceleration=_vec(msg.linear_acceleration),
            linear_acceleration_covariance=np.array(msg.linear_acceleration_covariance))
    if isinstance(msg, JointState):
        return T["sensor_msgs/msg/JointState"](
            header=_header(msg.stamp_ns, msg.frame_id), name=list(msg.name),
            position=np.array(msg.position, dtype=np.float64), velocity=np.array(msg.velocity, dtype=np.float64),
            effort=np.array(msg.effort, dtype=np.float64))
    if isinstance(msg, Odometry):
        g = "geometry_msgs/msg/"
        return T["nav_msgs/msg/Odometry"](
            header=_header(msg.stamp_ns, msg.frame_id), child_frame_id=msg.child_frame_id,
            pose=T[g + "PoseWithCovariance"](
                pose=T[g + "Pose"](position=T[g + "Point"](x=msg.position[0], y=msg.position[1], z=msg.position[2]),
                                   orientation=_quat(msg.orientation)),
                covariance=np.array(msg.pose_covariance)),
            twist=T[g + "TwistWithCovariance"](twist=T[g + "Twist"](linear=_vec(msg.linear),
                                                                     angular=_vec(msg.angular)),
                                               covariance=np.array(msg.twist_covariance)))
    if isinstance(msg, TFMessage):
        g = "geometry_msgs/msg/"
        return T["tf2_msgs/msg/TFMessage"](transforms=[
            T[g + "TransformStamped"](header=_header(tf.stamp_ns, tf.frame_id), child_frame_id=tf.child_frame_id,
                                      transform=T[g + "Transform"](translation=_vec(tf.translation),
                                                                   rotation=_quat(tf.rotation)))
            for tf in msg.transforms])
    if isinstance(msg, NavSatFix):
        return T["sensor_msgs/msg/NavSatFix"](
            header=_header(msg.stamp_ns, msg.frame_id),
            status=T["sensor_msgs/msg/NavSatStatus"](status=msg.status.status, service=msg.status.service),
            latitude=msg.latitude, longitude=msg.longitude, altitude=msg.altitude,
            position_covariance=np.array(msg.position_covariance),
            position_covariance_type=msg.position_covariance_type)
    raise TypeError(type(msg))


def from_rosbags(obj) -> Message:
    """The rosbags object's fields as an omnifuse dataclass (to compare decoded values field for field)."""
    kind = obj.__msgtype__

    def stamp(h):
        return h.stamp.sec * 1_000_000_000 + h.stamp.nanosec

    def v3(v):
        return (v.x, v.y, v.z)

    def q4(q):
        return (q.x, q.y, q.z, q.w)

    def tup(a):
        return tuple(float(x) for x in a)

    if kind == "sensor_msgs/msg/Imu":
        return Imu(stamp(obj.header), obj.header.frame_id, q4(obj.orientation), tup(obj.orientation_covariance),
                   v3(obj.angular_velocity), tup(obj.angular_velocity_covariance), v3(obj.linear_acceleration),
                   tup(obj.linear_acceleration_covariance))
    if kind == "sensor_msgs/msg/JointState":
        return JointState(stamp(obj.header), tuple(obj.name), tup(obj.position), tup(obj.velocity), tup(obj.effort),
                          obj.header.frame_id)
    if kind == "nav_msgs/msg/Odometry":
        p, t = obj.pose, obj.twist
        return Odometry(stamp(obj.header), obj.header.frame_id, obj.child_frame_id, v3(p.pose.position),
                        q4(p.pose.orientation), tup(p.covariance), v3(t.twist.linear), v3(t.twist.angular),
                        tup(t.covariance))
    if kind == "tf2_msgs/msg/TFMessage":
        from omnifuse.messages import TransformStamped
        return TFMessage(tuple(TransformStamped(stamp(tf.header), tf.header.frame_id, tf.child_frame_id,
                                                v3(tf.transform.translation), q4(tf.transform.rotation))
                               for tf in obj.transforms))
    if kind == "sensor_msgs/msg/NavSatFix":
        return NavSatFix(stamp(obj.header), obj.header.frame_id, NavSatStatus(int(obj.status.status),
                                                                              int(obj.status.service)),
                         obj.latitude, obj.longitude, obj.altitude, tup(obj.position_covariance),
                         int(obj.position_covariance_type))
    raise TypeError(kind)
