"""The ROS 2 message types omnifuse reads and writes, and their ``ros2msg`` schema text.

The schema text is what ``ros2 bag`` writes into an MCAP schema record (the message definition followed by
its dependencies, separated by ``====`` lines); rosbags generates it without a ROS install. Any MCAP reader
(Foxglove, mcap-ros2-support, rosbags, ``ros2 bag``) decodes omnifuse's channels with it.
"""

from __future__ import annotations

from functools import cache

from omnifuse.messages import Imu, JointState, Message, NavSatFix, Odometry, TFMessage

IMU = "sensor_msgs/msg/Imu"
JOINT_STATE = "sensor_msgs/msg/JointState"
ODOMETRY = "nav_msgs/msg/Odometry"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
NAV_SAT_FIX = "sensor_msgs/msg/NavSatFix"

SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"

TYPE_OF_CLASS: dict[type, str] = {Imu: IMU, JointState: JOINT_STATE, Odometry: ODOMETRY, TFMessage: TF_MESSAGE,
                                  NavSatFix: NAV_SAT_FIX}
"""The ROS 2 type each :mod:`omnifuse.messages` dataclass is written as."""

SUPPORTED_TYPES = tuple(TYPE_OF_CLASS.values())


def ros_type_of(msg: Message) -> str:
    """The ROS 2 type name of a message dataclass (``TypeError`` for anything else)."""
    try:
        return TYPE_OF_CLASS[type(msg)]
    except KeyError:
        raise TypeError(f"omnifuse writes JointState, Imu, Odometry, TFMessage or NavSatFix, "
                        f"not {type(msg).__name__}") from None


def normalise_type_name(name: str) -> str:
    """``sensor_msgs/Imu`` (ROS 1 / old bag spelling) -> ``sensor_msgs/msg/Imu``."""
    parts = name.split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name


@cache
def schema_text(ros_type: str) -> bytes:
    """The ``ros2msg`` definition of ``ros_type`` with its dependencies, as ``ros2 bag`` records it."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE).generate_msgdef(ros_type, ros_version=2)[0].encode()
