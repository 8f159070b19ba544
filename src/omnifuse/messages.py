"""The measurement and estimate vocabulary that every source, the pipeline and every sink share.

These mirror the ROS 2 messages of docs/contract.md field for field (with flat tuples for arrays and covariances,
row-major as ROS stores them), so an MCAP reader, the UDP datagram decoder, the simulator and user code on
the robot all produce the same objects, and the pipeline never sees a file format. Time is integer
nanoseconds of measurement time (``header.stamp``).

Roles say what a message is for, independently of its topic name (topics are remappable):

========================  ===================================  =============================
role                      type                                 default topic
========================  ===================================  =============================
``ROLE_JOINT_STATES``     :class:`JointState`                  ``/joint_states``
``ROLE_IMU``              :class:`Imu`                         ``/imu``
``ROLE_WHEEL_ODOM``       :class:`Odometry` (twist used)       ``/wheel/odom``
``ROLE_GROUND_TRUTH``     :class:`Odometry` or :class:`NavSatFix` ``/ground_truth/odom`` (``--truth /fix``)
``ROLE_ESTIMATE``         :class:`Odometry` (both covariances) ``/omnifuse/odom``
``ROLE_TF`` / static      :class:`TransformStamped` lists      ``/tf``, ``/tf_static``
========================  ===================================  =============================
"""

from __future__ import annotations

from dataclasses import dataclass

ROLE_JOINT_STATES = "joint_states"
ROLE_IMU = "imu"
ROLE_WHEEL_ODOM = "wheel_odom"
ROLE_GROUND_TRUTH = "ground_truth"
ROLE_ESTIMATE = "estimate"
ROLE_TF = "tf"
ROLE_TF_STATIC = "tf_static"

INPUT_ROLES = (ROLE_JOINT_STATES, ROLE_IMU, ROLE_WHEEL_ODOM, ROLE_GROUND_TRUTH, ROLE_TF_STATIC)

ZERO9: tuple[float, ...] = (0.0,) * 9
ZERO36: tuple[float, ...] = (0.0,) * 36
# ROS convention: orientation_covariance[0] = -1 means the IMU gives no orientation.
NO_ORIENTATION9: tuple[float, ...] = (-1.0,) + (0.0,) * 8


@dataclass(slots=True)
class JointState:
    """sensor_msgs/msg/JointState: per track joint, motor angle [rad] and motor rate [rad/s]; either may be empty."""

    stamp_ns: int
    name: tuple[str, ...]
    position: tuple[float, ...] = ()
    velocity: tuple[float, ...] = ()
    effort: tuple[float, ...] = ()
    frame_id: str = ""


@dataclass(slots=True)
class Imu:
    """sensor_msgs/msg/Imu in the IMU's frame: orientation in its own world frame, rate [rad/s], accel [m/s^2]."""

    stamp_ns: int
    frame_id: str
    orientation: tuple[float, float, float, float]  # x, y, z, w
    orientation_covariance: tuple[float, ...]
    angular_velocity: tuple[float, float, float]
    angular_velocity_covariance: tuple[float, ...]
    linear_acceleration: tuple[float, float, float]
    linear_acceleration_covariance: tuple[float, ...]

    @property
    def has_orientation(self) -> bool:
        return self.orientation_covariance[0] != -1.0


@dataclass(slots=True)
class Odometry:
    """nav_msgs/msg/Odometry: pose in ``frame_id``, twist in ``child_frame_id``, 6x6 covariances row-major."""

    stamp_ns: int
    frame_id: str
    child_frame_id: str
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]  # x, y, z, w
    pose_covariance: tuple[float, ...]
    linear: tuple[float, float, float]
    angular: tuple[float, float, float]
    twist_covariance: tuple[float, ...]


@dataclass(slots=True)
class TransformStamped:
    """geometry_msgs/msg/TransformStamped: the pose of ``child_frame_id`` in ``frame_id``."""

    stamp_ns: int
    frame_id: str
    child_frame_id: str
    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]  # x, y, z, w


@dataclass(slots=True)
class TFMessage:
    """tf2_msgs/msg/TFMessage."""

    transforms: tuple[TransformStamped, ...]

    @property
    def stamp_ns(self) -> int:
        return self.transforms[0].stamp_ns if self.transforms else 0


@dataclass(slots=True)
class NavSatStatus:
    """sensor_msgs/msg/NavSatStatus: ``status`` (-1 no fix, 0 fix, 1 SBAS, 2 GBAS) and the ``service`` bit mask."""

    status: int = 0
    service: int = 1


STATUS_NO_FIX = -1
"""NavSatStatus.status of a receiver without a fix."""
# sensor_msgs/NavSatFix position_covariance_type values.
COVARIANCE_TYPE_UNKNOWN = 0
COVARIANCE_TYPE_APPROXIMATED = 1
COVARIANCE_TYPE_DIAGONAL_KNOWN = 2
COVARIANCE_TYPE_KNOWN = 3


@dataclass(slots=True)
class NavSatFix:
    """sensor_msgs/msg/NavSatFix: WGS-84 latitude, longitude [deg], altitude [m]; ``position_covariance`` [m^2]
    in the ENU tangent plane at the fix (row-major 3x3), with its ``position_covariance_type``."""

    stamp_ns: int
    frame_id: str
    status: NavSatStatus
    latitude: float
    longitude: float
    altitude: float
    position_covariance: tuple[float, ...]
    position_covariance_type: int


Message = JointState | Imu | Odometry | TFMessage | NavSatFix
