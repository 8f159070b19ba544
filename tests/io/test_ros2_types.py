"""The vendored ROS 2 message definitions are rosbags' (ROS 2 Humble) text, byte for byte."""

from __future__ import annotations

import pytest

from omnifuse.io.ros2_types import VENDORED_TYPES, schema_text

rosbags_typesys = pytest.importorskip("rosbags.typesys")


@pytest.mark.parametrize("ros_type", VENDORED_TYPES)
def test_vendored_definition_equals_rosbags_humble(ros_type: str) -> None:
    store = rosbags_typesys.get_typestore(rosbags_typesys.Stores.ROS2_HUMBLE)
    assert schema_text(ros_type) == store.generate_msgdef(ros_type, ros_version=2)[0].encode()


def test_another_type_comes_from_rosbags_and_an_unknown_one_is_a_key_error() -> None:
    assert schema_text("std_msgs/msg/String").startswith(b"string data")
    with pytest.raises(KeyError):
        schema_text("no_msgs/msg/Nothing")
