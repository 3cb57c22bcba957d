"""tf2_msgs built from its definitions (src/tf2_msgs): importable, and on the wire
with the real package's type hash, so a full ROS 2 install's tools read our /tf."""
from __future__ import annotations

import time

import pytest

pytestmark = pytest.mark.ros

# `ros2 topic info -v /tf` on a ROS 2 Jazzy install (tf2_msgs from ros2/geometry2).
TFMESSAGE_RIHS01 = "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"


def test_tfmessage_round_trips_through_serialization():
    from geometry_msgs.msg import TransformStamped
    from rclpy.serialization import deserialize_message, serialize_message
    from tf2_msgs.msg import TF2Error, TFMessage

    tf = TransformStamped(child_frame_id="base_scan")
    tf.header.frame_id = "base_link"
    tf.transform.translation.z = 0.2
    back = deserialize_message(serialize_message(TFMessage(transforms=[tf])), TFMessage)
    assert back.transforms[0].child_frame_id == "base_scan"
    assert back.transforms[0].transform.translation.z == pytest.approx(0.2)
    assert TF2Error.TIMEOUT_ERROR == 5


def test_tfmessage_type_hash_is_the_real_packages(rclpy_node):
    from tf2_msgs.msg import TFMessage

    rclpy_node.create_publisher(TFMessage, "/uesf_test_tf_hash", 1)
    deadline = time.monotonic() + 10.0
    infos = []
    while not infos and time.monotonic() < deadline:
        infos = rclpy_node.get_publishers_info_by_topic("/uesf_test_tf_hash")
        time.sleep(0.05)
    assert infos, "own publisher not in the graph"
    assert infos[0].topic_type == "tf2_msgs/msg/TFMessage"
    assert str(infos[0].topic_type_hash) == TFMESSAGE_RIHS01
