"""The vendored ROS 2 message definitions are rosbags' (ROS 2 Humble) text, byte for byte."""

from __future__ import annotations

import pytest

from omnifuse.io.ros2_types import VENDORED_TYPES, schema_text

rosbags_typesys = pytest.importorskip("rosbags.typesys")


@pytest.mark.parametrize("ros_type", VENDORED_TYPES)
def test_vendored_definition_equals_rosbags_humble(ros_type: str) -> None:
    store = rosbags_typesys.get_typestore(rosbags_typesys.Stores.ROS2_HUMBLE)
    assert schema_text(ros_type) == store.generate_msgdef(ros_type, ros_version=2)[0].encode()


def test_an_unknown_type_has_no_definition() -> None:
    with pytest.raises(KeyError, match="no vendored"):
        schema_text("sensor_msgs/msg/LaserScan")
