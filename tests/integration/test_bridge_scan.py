"""The bridge's /scan and /tf_static over real DDS (a real bridge process, real MuJoCo)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from test_bridge_node import START_TIMEOUT_S, Recorder, stamp_ns, start_bridge

pytestmark = [pytest.mark.ros, pytest.mark.sim]

SMALL = (64, 48)      # (W, H) test camera
EPISODE = ("test", "multi", 2)


def test_scan_matches_the_world_and_the_mounts_are_latched(rclpy_node, spawn, ros2_cmd):
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import LaserScan
    from tf2_msgs.msg import TFMessage

    from uesf_sim_bridge.task.episodes import build_world, generate_episode
    from uesf_sim_bridge.world.scan import LaserScanner

    rec = Recorder(rclpy_node)
    scans, static, tf = [], [], []
    # sensor-data QoS, as a lidar consumer (the collision monitor) subscribes
    rclpy_node.create_subscription(LaserScan, "/scan", scans.append, qos_profile_sensor_data)
    rclpy_node.create_subscription(TFMessage, "/tf", tf.append, 10)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    rclpy_node.create_subscription(TFMessage, "/tf_static", static.append, latched)
    split, setting, index = EPISODE
    proc = start_bridge(spawn, ros2_cmd, "bridge_scan", mode="lockstep", split=split,
                        setting=setting, episode_index=index, seek_budget=4,
                        image_width=SMALL[0], image_height=SMALL[1], lockstep_timeout_s=30.0)
    rec.on_image = lambda msg: rec.send(0.0, 0.5)
    assert rec.spin_until(lambda: rec.events("end"), START_TIMEOUT_S, proc), proc.output()
    rec.spin_for(0.3)

    # one scan per published frame, stamped like it, in base_scan, the fan
    assert len(scans) == len(rec.msgs["image"]) >= 4
    assert [stamp_ns(s.header.stamp) for s in scans] == \
        [stamp_ns(i.header.stamp) for i in rec.msgs["image"]]
    s0 = scans[0]
    assert s0.header.frame_id == "base_scan"
    assert len(s0.ranges) == 720
    assert s0.angle_min == pytest.approx(-math.pi)
    assert s0.angle_increment == pytest.approx(math.radians(0.5))
    assert (s0.range_min, s0.range_max) == pytest.approx((0.05, 12.0))
    assert s0.scan_time == pytest.approx(0.1)
    # frame 0's scan is the in-process scanner's on the same episode, beam for beam
    expected = LaserScanner(build_world(generate_episode(split, setting, index))).scan()
    np.testing.assert_allclose(np.array(s0.ranges, dtype=np.float32), expected, atol=1e-5)
    # the robot turns in place: the walls come round, the scan changes
    assert not np.allclose(np.array(scans[-1].ranges), np.array(s0.ranges))

    # the mounts, published once at start-up before any subscriber matched, still
    # arrive (transient local)
    assert static, proc.output()
    mounts = {(t.header.frame_id, t.child_frame_id): t.transform for t in static[0].transforms}
    assert set(mounts) == {("base_link", "camera_optical"), ("base_link", "base_scan")}
    cam = mounts[("base_link", "camera_optical")]
    assert (cam.rotation.x, cam.rotation.y, cam.rotation.z, cam.rotation.w) == \
        pytest.approx((-0.5, 0.5, -0.5, 0.5))
    assert cam.translation.z == pytest.approx(1.10)
    assert mounts[("base_link", "base_scan")].translation.z == pytest.approx(0.20)
    # /tf carries odom -> base_link every step
    assert tf and tf[0].transforms[0].header.frame_id == "odom"
    assert tf[0].transforms[0].child_frame_id == "base_link"


def test_scan_noise_parameters_and_a_bad_one(rclpy_node, spawn, ros2_cmd):
    bad = start_bridge(spawn, ros2_cmd, "bridge_bad_scan", scan_dropout_prob=1.5)
    bad.popen.wait(START_TIMEOUT_S)
    assert bad.popen.returncode != 0
    assert "scan_dropout_prob" in bad.output()
