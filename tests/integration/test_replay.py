"""`replay`: recorded timing scaled by --rate, /clock, the recorded QoS, and one
clear line for each kind of bad input.  Real bags on disk, real DDS."""
from __future__ import annotations

import subprocess
import threading
import time

import pytest

from uesf_bringup.bags import BagWriter, QosSpec

FRAMES = 10           # camera frames in the synthetic bag
PERIOD_NS = 100_000_000   # 10 Hz, the control rate
INSTRUCTION = "Find the short man with a red cap in the office and follow him."


def _make_bag(path, camera=True, extra_type=None):
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Image
    from std_msgs.msg import String
    w = BagWriter(path)
    w.add_topic("/uesf/instruction", "std_msgs/msg/String", [QosSpec.for_class("latched")])
    w.write("/uesf/instruction", 0, serialize_message(String(data=INSTRUCTION)))
    if camera:
        w.add_topic("/camera/image_raw", "sensor_msgs/msg/Image", [QosSpec.for_class("sensor")])
        for i in range(FRAMES):
            m = Image(height=24, width=32, encoding="rgb8", step=96, data=bytes([i]) * 2304)
            m.header.stamp.sec = i
            w.write("/camera/image_raw", (i + 1) * PERIOD_NS, serialize_message(m))
    if extra_type:
        w.add_topic("/markers", extra_type, [QosSpec()])
        w.write("/markers", PERIOD_NS, bytes([0, 1, 0, 0, 0, 0, 0, 0]))
    w.close()
    return path


def _run(ros2_cmd, *args, timeout=60):
    return subprocess.run([ros2_cmd, "run", "uesf_bringup", "replay", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout)


def _one_error_line(proc, needle):
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert needle in lines[0], lines[0]


def test_bad_inputs_give_one_clear_line(tmp_path, ros2_cmd):
    _one_error_line(_run(ros2_cmd, tmp_path / "nope"), "does not exist")
    nocam = _make_bag(tmp_path / "nocam", camera=False)
    _one_error_line(_run(ros2_cmd, nocam), "has no camera topic /camera/image_raw")
    # visualization_msgs is a Jazzy type, but its Python package is not installed here.
    markers = _make_bag(tmp_path / "markers", extra_type="visualization_msgs/msg/MarkerArray")
    _one_error_line(_run(ros2_cmd, markers, "--topics", "/camera/image_raw", "/markers", "--delay", "0"),
                    "cannot decode type 'visualization_msgs/msg/MarkerArray'")
    # A bag cut in half (summary and footer gone): corrupt, with the recovery hint.
    good = _make_bag(tmp_path / "cut")
    f = good / "cut.mcap"
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    _one_error_line(_run(ros2_cmd, good), "truncated or corrupt")
    # A killed recorder's bag (no metadata.yaml): says how to recover it.
    (good / "metadata.yaml").unlink()
    _one_error_line(_run(ros2_cmd, good), "bag_recover")


@pytest.mark.ros
@pytest.mark.parametrize("rate", [1.0, 2.5])
def test_replay_timing_clock_and_qos(tmp_path, rclpy_node, ros2_cmd, rate):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Image
    from std_msgs.msg import String
    bag = _make_bag(tmp_path / "bag", extra_type="visualization_msgs/msg/MarkerArray")
    frames, clocks, instructions = [], [], []
    node = rclpy_node
    node.create_subscription(Image, "/camera/image_raw",
                             lambda m: frames.append((time.monotonic(), m.header.stamp.sec)),
                             qos_profile_sensor_data)
    node.create_subscription(Clock, "/clock", lambda m: clocks.append(
        m.clock.sec * 10**9 + m.clock.nanosec), 100)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    node.create_subscription(String, "/uesf/instruction", lambda m: instructions.append(m.data),
                             latched)
    ex = SingleThreadedExecutor(context=node.context)
    ex.add_node(node)
    stop = threading.Event()
    qos_seen = {}

    def spin():
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.02)
            for topic in ("/camera/image_raw", "/uesf/instruction"):
                if topic not in qos_seen:
                    infos = node.get_publishers_info_by_topic(topic)
                    if infos:
                        qos_seen[topic] = infos[0].qos_profile
    th = threading.Thread(target=spin, daemon=True)
    th.start()
    try:
        proc = _run(ros2_cmd, bag, "--rate", rate, "--clock", "--wait-subscribers", "1",
                    "--delay", "0.5")
    finally:
        time.sleep(0.2)
        stop.set()
        th.join(5)
        ex.shutdown()
    assert proc.returncode == 0, proc.stderr
    # The marker topic cannot be decoded here: skipped with a warning, the rest plays.
    assert "skipping /markers" in proc.stderr
    assert [s for _, s in frames] == list(range(FRAMES)), proc.stderr
    span = frames[-1][0] - frames[0][0]
    expected = (FRAMES - 1) * PERIOD_NS / 1e9 / rate
    assert abs(span - expected) < 0.35 * expected + 0.05, (span, expected)
    assert instructions == [INSTRUCTION]
    assert clocks and clocks == sorted(clocks)
    assert clocks[-1] == FRAMES * PERIOD_NS
    assert qos_seen["/camera/image_raw"].reliability == ReliabilityPolicy.BEST_EFFORT
    assert qos_seen["/uesf/instruction"].durability == DurabilityPolicy.TRANSIENT_LOCAL


@pytest.mark.ros
def test_replay_loops_until_sigterm(tmp_path, rclpy_node, ros2_cmd):
    import signal

    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image
    bag = _make_bag(tmp_path / "bag")
    stamps = []
    rclpy_node.create_subscription(Image, "/camera/image_raw",
                                   lambda m: stamps.append(m.header.stamp.sec),
                                   qos_profile_sensor_data)
    ex = SingleThreadedExecutor(context=rclpy_node.context)
    ex.add_node(rclpy_node)
    proc = subprocess.Popen([ros2_cmd, "run", "uesf_bringup", "replay", str(bag), "--loop",
                             "--rate", "4", "--wait-subscribers", "1", "--delay", "0.3"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while len(stamps) < 2 * FRAMES + 2 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
        ex.shutdown()
    assert proc.returncode == 0, err
    # The bag came round again: frame 0 follows frame FRAMES-1.
    assert stamps[:FRAMES] == list(range(FRAMES)) and stamps[FRAMES:FRAMES + 2] == [0, 1], stamps
