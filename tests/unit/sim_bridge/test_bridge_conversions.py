"""The bridge's pure parts: message conversions, watchdog, lockstep gate, config.

No ROS graph here (message classes only); the node is tested over real DDS in
test_bridge_node.py.
"""
import json
import math

import numpy as np
import pytest
from geometry_msgs.msg import Twist, TwistStamped
from std_msgs.msg import String

from uesf_policy_node.conversions import yaw_to_quaternion
from uesf_sim_bridge.ros import conversions as conv
from uesf_sim_bridge.ros.bridge_core import BridgeConfig, BridgeConfigError, CommandWatchdog, LockstepGate


def test_image_msg_is_rgb8_row_major():
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, size=(4, 6, 3), dtype=np.uint8)   # (H, W, 3)
    msg = conv.image_msg(frame, 1_500_000_000, "camera_optical")
    assert (msg.height, msg.width, msg.encoding, msg.step) == (4, 6, "rgb8", 18)
    assert msg.header.frame_id == "camera_optical"
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1, 500_000_000)
    back = np.frombuffer(bytes(msg.data), dtype=np.uint8).reshape(4, 6, 3)
    np.testing.assert_array_equal(back, frame)


@pytest.mark.parametrize("bad", [np.zeros((4, 6), np.uint8), np.zeros((4, 6, 3), np.float32),
                                 np.zeros((0, 6, 3), np.uint8), np.zeros((4, 6, 4), np.uint8)])
def test_image_msg_rejects_non_rgb(bad):
    with pytest.raises(ValueError, match="uint8 RGB"):
        conv.image_msg(bad, 0, "cam")


@pytest.mark.parametrize("w,h", [(128, 128), (640, 480)])
def test_camera_info_matches_hfov(w, h):
    msg = conv.camera_info_msg(w, h, 90.0, 0, "camera_optical")
    fx, cx, fy, cy = msg.k[0], msg.k[2], msg.k[4], msg.k[5]
    # A ray through the left/right image border is at +-HFOV/2 from the axis.
    hfov = 2.0 * math.degrees(math.atan2(w / 2.0, fx))
    assert hfov == pytest.approx(90.0)
    assert fy == pytest.approx(fx)
    assert (cx, cy) == ((w - 1) / 2.0, (h - 1) / 2.0)
    assert msg.p[0] == fx and msg.p[10] == 1.0 and list(msg.d) == [0.0] * 5
    assert (msg.width, msg.height) == (w, h)


def test_optical_rotation_maps_axes():
    # base_link x (forward) must be optical +z; base y (left) optical -x; base z (up) optical -y.
    x, y, z, w = conv.OPTICAL_FROM_BASE_QUAT
    q = np.array([w, x, y, z])

    def rotate(v):  # rotate v by quaternion q (optical frame expressed in base): R @ v
        qw, qv = q[0], q[1:]
        return v + 2.0 * np.cross(qv, np.cross(qv, v) + qw * v)

    # The columns of R are the optical axes in base coordinates.
    np.testing.assert_allclose(rotate(np.array([0, 0, 1.0])), [1, 0, 0], atol=1e-12)   # z_opt = x_base
    np.testing.assert_allclose(rotate(np.array([1.0, 0, 0])), [0, -1, 0], atol=1e-12)  # x_opt = -y_base
    np.testing.assert_allclose(rotate(np.array([0, 1.0, 0])), [0, 0, -1], atol=1e-12)  # y_opt = -z_base
    # MuJoCo camera (looks along -z, +y up) -> optical (looks along +z, +y down).
    np.testing.assert_array_equal(conv.OPTICAL_FROM_MUJOCO_CAMERA @ [0, 0, -1.0], [0, 0, 1.0])
    np.testing.assert_array_equal(conv.OPTICAL_FROM_MUJOCO_CAMERA @ [0, 1.0, 0], [0, -1.0, 0])


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.9, math.pi])
def test_yaw_quaternion_round_trip(yaw):
    q = conv.yaw_to_quaternion(yaw)
    assert q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w == pytest.approx(1.0)
    assert conv.wrap_angle(conv.quaternion_to_yaw(q) - yaw) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.9, math.pi, 12.0])
def test_quaternion_message_is_the_policy_nodes_tuple(yaw):
    """The bridge's Quaternion and the policy node's waypoint orientation come from one function."""
    q = conv.yaw_to_quaternion(yaw)
    assert (q.x, q.y, q.z, q.w) == yaw_to_quaternion(yaw)


def test_relative_heading_is_wrapped_to_minus_pi_inclusive():
    """Odometry headings lie in [-pi, pi) like the metrics' bearings (one wrap_angle); within
    2e-15 rad of atan2(sin, cos), and a half turn is -pi, the same rotation as +pi."""
    rng = np.random.default_rng(0)
    for oyaw, yaw in rng.uniform(-7.0, 7.0, size=(200, 2)):
        _, _, rel = conv.relative_pose((0.0, 0.0, oyaw), (1.0, 1.0, yaw))
        assert -math.pi <= rel < math.pi
        assert rel == pytest.approx(math.atan2(math.sin(yaw - oyaw), math.cos(yaw - oyaw)), abs=2e-15)
    _, _, half_turn = conv.relative_pose((0.0, 0.0, 0.0), (0.0, 0.0, math.pi))
    assert half_turn == -math.pi


def test_relative_pose_and_body_twist():
    origin = (1.0, 2.0, math.pi / 2)          # facing +y
    # One metre ahead of the origin (along +y in world) is x = +1 in the origin frame.
    x, y, yaw = conv.relative_pose(origin, (1.0, 3.0, math.pi / 2))
    assert (x, y, yaw) == pytest.approx((1.0, 0.0, 0.0), abs=1e-12)
    # Driving forward 0.1 m while heading +y, in 0.1 s: vx = 1 m/s in base_link.
    vx, vy, wz = conv.body_twist((0.0, 0.0, math.pi / 2), (0.0, 0.1, math.pi / 2), 0.1)
    assert (vx, vy, wz) == pytest.approx((1.0, 0.0, 0.0), abs=1e-9)
    # Turning in place across the +-pi seam: wz keeps its sign.
    _, _, wz = conv.body_twist((0, 0, math.pi - 0.05), (0, 0, -math.pi + 0.05), 0.1)
    assert wz == pytest.approx(1.0)


def test_odometry_and_pose_array():
    odom = conv.odometry_msg((0.5, -0.2, 0.3), (0.8, 0.0, -0.4), 2_000_000_000, "odom", "base_link")
    assert (odom.header.frame_id, odom.child_frame_id) == ("odom", "base_link")
    assert odom.pose.pose.position.x == 0.5 and odom.twist.twist.angular.z == -0.4
    assert conv.quaternion_to_yaw(odom.pose.pose.orientation) == pytest.approx(0.3)
    arr = conv.pose_array_msg(np.array([[1, 2, 0], [3, 4, 1.0]]), 0, "world")
    assert [p.position.x for p in arr.poses] == [1.0, 3.0]     # order kept: index 0 = target
    assert arr.header.frame_id == "world"


def test_command_from_twist_and_stamped():
    t = Twist()
    t.linear.x, t.angular.z = 0.4, -1.0
    assert conv.command_from_msg(t) == (0.4, -1.0, True)
    ts = TwistStamped()
    ts.twist.linear.x, ts.twist.angular.z = 0.2, float("nan")
    v, omega, finite = conv.command_from_msg(ts)
    assert v == 0.2 and not finite


def test_episode_event_json_is_strict():
    msg = conv.episode_event_msg({"event": "end", "spl": float("nan"), "n": np.int64(3),
                                  "xy": np.array([1.5, 2.0]), "ok": np.bool_(True)})
    event = json.loads(msg.data)    # strict JSON: NaN became null
    assert event == {"event": "end", "spl": None, "n": 3, "xy": [1.5, 2.0], "ok": True}
    assert conv.parse_episode_event(msg) == event
    with pytest.raises(ValueError):
        conv.parse_episode_event(String(data="not json"))
    with pytest.raises(ValueError):
        conv.episode_event_msg({"outcome": "x"})


def test_stamps_are_exact_nanoseconds():
    for k in (0, 1, 7, 12345):
        ns = k * 100_000_000
        assert conv.ns_from_stamp(conv.stamp_from_ns(ns)) == ns


def test_watchdog_stops_after_timeout():
    wd = CommandWatchdog(timeout_s=0.5)
    assert wd.command(0.0) == (0.0, 0.0)            # nothing received yet: stop
    wd.update(0.6, 1.0, now=10.0)
    assert wd.command(10.49) == (0.6, 1.0)
    assert not wd.just_expired(10.3)
    assert wd.just_expired(10.5)                    # once, when the silence passes 0.5 s
    assert not wd.just_expired(10.7)
    assert wd.command(10.5) == (0.0, 0.0)


def test_lockstep_gate_one_command_per_frame():
    gate = LockstepGate(timeout_s=1.0)
    assert not gate.offer()                          # no frame pending: ignored
    gate.published(stamp_ns=300, now=0.0)
    assert not gate.offer(stamp_ns=200)              # answers an older frame: ignored
    assert gate.offer(stamp_ns=300)
    assert not gate.offer()                          # a second command for the same frame
    gate.published(stamp_ns=400, now=5.0)
    assert not gate.due_republish(5.5)
    assert gate.due_republish(6.0) and gate.republished == 1
    assert not gate.due_republish(6.5)               # the timeout restarts after a re-publish
    assert gate.offer(stamp_ns=0)                    # an unstamped command answers the latest


@pytest.mark.parametrize("kwargs,match", [
    ({"mode": "fast"}, "mode must be one of"),
    ({"split": "dev"}, "split must be one of"),
    ({"setting": "crowd"}, "setting must be one of"),
    ({"cmd_timeout_s": 0.0}, "cmd_timeout_s"),
    ({"num_episodes": 0}, "num_episodes"),
    ({"image_width": 0}, "image_width"),
    ({"episode_file": "a.jsonl", "episode_ids": ("x",)}, "not both"),
])
def test_config_rejects_bad_values(kwargs, match):
    with pytest.raises(BridgeConfigError, match=match):
        BridgeConfig(**kwargs)


def test_config_defaults_are_the_policy_size():
    cfg = BridgeConfig(episode_ids=(" a ", "", "b"))
    assert (cfg.image_width, cfg.image_height, cfg.mode) == (128, 128, "realtime")
    assert cfg.episode_ids == ("a", "b")
