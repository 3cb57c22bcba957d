"""`ros2 run uesf_policy_node collision_monitor` as a real process over real DDS,
with the shipped parameter file (config/collision_monitor.yaml).

The test side plays the lidar (LaserScan in base_scan plus its /tf_static mount)
and the policy (Twist on cmd_vel_in), and records /cmd_vel and the monitor's
state.  One process serves the ordered checks of the first test, ending with
SIGTERM; start-up errors get their own processes.
"""
from __future__ import annotations

import json
import math
import signal
import threading
import time

import pytest

from helpers import REPO, Proc

pytestmark = pytest.mark.ros

SCAN_HZ = 10.0
BEAMS = 720
START_TIMEOUT_S = 60.0
WAIT_S = 5.0
MOUNT_Z = 0.2
PARAMS = REPO / "src/uesf_bringup/config/collision_monitor.yaml"


class LidarAndPolicy:
    """The test side: a 10 Hz lidar thread, a command publisher, recorders."""

    def __init__(self, node, stamped: bool = False):
        from geometry_msgs.msg import TransformStamped, Twist, TwistStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import LaserScan
        from std_msgs.msg import String
        from tf2_msgs.msg import TFMessage

        self.node = node
        self._lock = threading.Lock()
        self.cmds: list = []                    # (monotonic, Twist[Stamped]) on /cmd_vel
        self.states: list = []                  # (monotonic, dict) on the state topic
        self.stamped = stamped
        cmd_type = TwistStamped if stamped else Twist
        node.create_subscription(cmd_type, "/cmd_vel", self._keep(self.cmds, lambda m: m), 50)
        node.create_subscription(String, "/collision_monitor_state",
                                 self._keep(self.states, lambda m: json.loads(m.data)), 50)
        self.cmd_pub = node.create_publisher(cmd_type, "/cmd_vel_in", 10)
        self.scan_pub = node.create_publisher(LaserScan, "/scan", 10)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.tf_pub = node.create_publisher(TFMessage, "/tf_static", latched)
        mount = TransformStamped(child_frame_id="base_scan")
        mount.header.frame_id = "base_link"
        mount.transform.translation.z = MOUNT_Z
        self.tf_pub.publish(TFMessage(transforms=[mount]))
        self._LaserScan, self._Twist = LaserScan, cmd_type
        self.wall_at = math.inf                 # distance of a wall across the path; inf = none
        self.lidar_on = True
        self.malformed = None                   # callable() -> LaserScan, sent instead
        self._stop = threading.Event()
        self._executor = SingleThreadedExecutor(context=node.context)
        self._executor.add_node(node)
        self._threads = [threading.Thread(target=self._executor.spin, daemon=True),
                         threading.Thread(target=self._lidar_loop, daemon=True)]
        for t in self._threads:
            t.start()

    def _keep(self, store, conv):
        def cb(msg):
            with self._lock:
                store.append((time.monotonic(), conv(msg)))
        return cb

    def scan_msg(self):
        msg = self._LaserScan()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.header.frame_id = "base_scan"
        msg.angle_min = -math.pi
        msg.angle_increment = 2 * math.pi / BEAMS
        msg.angle_max = msg.angle_min + (BEAMS - 1) * msg.angle_increment
        msg.range_min, msg.range_max, msg.scan_time = 0.05, 12.0, 0.1
        ranges = []
        for k in range(BEAMS):
            a = msg.angle_min + k * msg.angle_increment
            c = math.cos(a)
            ranges.append(self.wall_at / c if c > 1e-6 and self.wall_at / c <= 12.0 else math.inf)
        msg.ranges = ranges
        return msg

    def _lidar_loop(self):
        while not self._stop.wait(1.0 / SCAN_HZ):
            if self.malformed is not None:
                self.scan_pub.publish(self.malformed())
            elif self.lidar_on:
                self.scan_pub.publish(self.scan_msg())

    def answer(self, v: float, omega: float, timeout: float = WAIT_S, fail: bool = True):
        """Send one command; (the /cmd_vel that answers it, the state with it).  No answer within
        timeout: the test fails, or with fail=False None is returned (the caller asks again)."""
        t0 = time.monotonic()
        with self._lock:
            n_cmd, n_state = len(self.cmds), len(self.states)
        msg = self._Twist()
        twist = msg.twist if self.stamped else msg
        twist.linear.x, twist.angular.z = float(v), float(omega)
        if self.stamped:
            msg.header.stamp.sec, msg.header.stamp.nanosec = 42, 500
        self.cmd_pub.publish(msg)
        deadline = t0 + timeout
        while time.monotonic() < deadline:
            with self._lock:
                # each output is a (command, state) pair; skip the watchdog's held zeros
                for i in range(n_state, min(len(self.states), n_state + len(self.cmds) - n_cmd)):
                    if self.states[i][1]["polygon"] != "no_input":
                        return self.cmds[n_cmd + i - n_state][1], self.states[i][1]
            time.sleep(0.01)
        if not fail:
            return None
        pytest.fail(f"no /cmd_vel answered ({v}, {omega}) within {timeout} s")

    def states_since(self, t0: float) -> list[dict]:
        with self._lock:
            return [s for t, s in self.states if t >= t0]

    def close(self):
        self._stop.set()
        self._executor.shutdown()
        for t in self._threads:
            t.join(5)


def monitor_cmd(ros2_cmd, repo_root, *extra) -> list[str]:
    return [ros2_cmd, "run", "uesf_policy_node", "collision_monitor", "--ros-args",
            "--params-file", str(PARAMS), *extra]


def test_monitor_over_dds(rclpy_node, ros2_cmd, repo_root, tmp_path):
    from sensor_msgs.msg import LaserScan

    side = LidarAndPolicy(rclpy_node)
    side.lidar_on = False
    proc = Proc(monitor_cmd(ros2_cmd, repo_root), tmp_path / "monitor.log")
    try:
        assert proc.wait_for("zones:", START_TIMEOUT_S), proc.output()
        # the monitor's subscriptions are matched before the first command
        deadline = time.monotonic() + WAIT_S
        while rclpy_node.count_subscribers("/cmd_vel_in") == 0 and time.monotonic() < deadline:
            time.sleep(0.05)

        # no scan yet: stop
        cmd, state = side.answer(0.5, 0.2)
        assert (cmd.linear.x, cmd.angular.z) == (0.0, 0.0)
        assert (state["action"], state["polygon"]) == ("stop", "stale_scan")

        def answer_fresh(v, omega):
            """The answer on a fresh scan: a loaded machine can delay the lidar thread past
            source_timeout, and a stale scan rightly stops the base; ask again then."""
            deadline = time.monotonic() + WAIT_S
            cmd, state = side.answer(v, omega)
            while state["polygon"] == "stale_scan" and time.monotonic() < deadline:
                time.sleep(0.1)
                cmd, state = side.answer(v, omega)
            return cmd, state

        # a clear scan (until the first one has reached the monitor): the command passes unchanged
        side.lidar_on = True
        cmd, state = answer_fresh(0.5, 0.2)
        assert (cmd.linear.x, cmd.angular.z) == pytest.approx((0.5, 0.2))
        assert state["action"] == "do_nothing"

        # a wall 0.3 m ahead (inside PolygonStop): forward is stopped (turning passes: a
        # disc base), backing away is not stopped
        side.wall_at = 0.3
        time.sleep(0.5)
        cmd, state = answer_fresh(0.5, 0.2)
        assert (cmd.linear.x, cmd.angular.z) == pytest.approx((0.0, 0.2))
        assert (state["action"], state["polygon"]) == ("stop", "PolygonStop")
        cmd, state = answer_fresh(-0.2, 0.0)
        assert cmd.linear.x == pytest.approx(-0.2)

        # a wall 0.45 m ahead (in PolygonSlow only): v scaled by its ratio
        from uesf_policy_node.collision_monitor import load_params_file
        ratio = {p.name: p for p in load_params_file(PARAMS).polygons}["PolygonSlow"].slowdown_ratio
        side.wall_at = 0.45
        time.sleep(0.5)
        cmd, state = answer_fresh(0.2, 0.4)
        assert (state["action"], state["polygon"]) == ("slowdown", "PolygonSlow")
        assert (cmd.linear.x, cmd.angular.z) == pytest.approx((0.2 * ratio, 0.4))

        # a burst of malformed scans: dropped with an error, the node keeps going
        side.wall_at = math.inf
        bad = [lambda: LaserScan(angle_increment=0.0, range_max=12.0, ranges=[1.0] * 10),
               lambda: LaserScan(angle_increment=0.01, range_max=float("nan"), ranges=[1.0]),
               lambda: LaserScan(angle_increment=0.01, range_max=12.0, ranges=[])]
        k = [0]

        def malformed():
            k[0] += 1
            return bad[k[0] % len(bad)]()
        side.malformed = malformed
        assert proc.wait_for("malformed scan on /scan dropped", WAIT_S), proc.output()
        time.sleep(0.3)
        side.malformed = None
        time.sleep(0.3)
        cmd, state = side.answer(0.3, 0.0)
        assert cmd.linear.x == pytest.approx(0.3)
        assert proc.popen.poll() is None

        # the scan stops: after source_timeout (0.5 s) the base is stopped
        side.lidar_on = False
        time.sleep(1.0)
        cmd, state = side.answer(0.3, 0.0)
        assert (cmd.linear.x, state["polygon"]) == (0.0, "stale_scan")
        side.lidar_on = True
        time.sleep(0.5)
        cmd, state = side.answer(0.3, 0.0)
        assert cmd.linear.x == pytest.approx(0.3)

        # the policy goes silent: the monitor holds zero on its input timeout
        t0 = time.monotonic()
        time.sleep(1.5)
        held = [s for s in side.states_since(t0) if s["polygon"] == "no_input"]
        assert len(held) >= 5 and all(s["v"] == 0.0 for s in held)
        assert proc.wait_for("holding zero", 1.0)

        # SIGTERM: the last command is zero
        side.answer(0.3, 0.0)
        rc = proc.stop(signal.SIGTERM)
        time.sleep(0.5)
        assert rc == 0, proc.output()
        with side._lock:
            last = side.cmds[-1][1]
        assert (last.linear.x, last.angular.z) == (0.0, 0.0)
        assert "shutdown: published zero velocity" in proc.output()
    finally:
        proc.stop()
        side.close()


@pytest.mark.parametrize("override, words", [
    ("PolygonStop.action_type:=limit", "action_type must be one of"),
    ("PolygonSlow.slowdown_ratio:=1.5", "PolygonSlow.slowdown_ratio"),
    ("PolygonStop.points:=[[0.4, 0.2], [0.4]]", "points"),
    ("scan.type:=pointcloud", "scan.type must be 'scan'"),
    ("executor:=multi_threaded", "executor must be one of"),
])
def test_bad_parameters_end_start_up_with_one_line(ros2_cmd, repo_root, tmp_path, override, words):
    proc = Proc(monitor_cmd(ros2_cmd, repo_root, "-p", override), tmp_path / "bad.log")
    proc.popen.wait(START_TIMEOUT_S)
    out = proc.output()
    proc.stop()
    assert proc.popen.returncode == 2, out
    lines = [ln for ln in out.splitlines() if "start-up failed" in ln]
    assert len(lines) == 1 and words in lines[0], out


@pytest.mark.parametrize("executor", ["events", "single_threaded"])
def test_stamped_commands_keep_their_stamp(rclpy_node, ros2_cmd, repo_root, tmp_path, executor):
    """enable_stamped_cmd_vel: TwistStamped in and out; the input's stamp is kept (the
    lockstep bridge matches a stamped command to its frame by it).  On either executor
    (the first test runs the default, events)."""
    side = LidarAndPolicy(rclpy_node, stamped=True)       # a clear scan, the base_scan mount
    proc = Proc(monitor_cmd(ros2_cmd, repo_root, "-p", "enable_stamped_cmd_vel:=true",
                            "-p", f"executor:={executor}"), tmp_path / "stamped.log")
    try:
        assert proc.wait_for("zones:", START_TIMEOUT_S), proc.output()
        deadline = time.monotonic() + WAIT_S
        while rclpy_node.count_subscribers("/cmd_vel_in") == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        # Until the monitor has a fresh scan it holds zero (stale source = stop), and until our
        # /cmd_vel subscription has matched its publisher an answer can be lost: ask again until the
        # command passes (event-driven, so a loaded machine only makes it wait longer).
        deadline = time.monotonic() + WAIT_S
        got = None
        while time.monotonic() < deadline:
            got = side.answer(0.3, 0.1, timeout=1.0, fail=False)   # stamped 42.000000500 s
            if got is not None and got[0].twist.linear.x != 0.0:
                break
            time.sleep(0.1)
        assert got is not None, f"no /cmd_vel answered within {WAIT_S} s\n" + proc.output()
        out, state = got
        assert (out.header.stamp.sec, out.header.stamp.nanosec) == (42, 500)
        assert out.header.frame_id == "base_link"
        assert (out.twist.linear.x, out.twist.angular.z) == pytest.approx((0.3, 0.1))
    finally:
        proc.stop()
        side.close()


def test_events_executor_falls_back_where_rclpy_has_none(rclpy_node, monkeypatch):
    """executor events: rclpy's EventsExecutor where installed; else the SingleThreadedExecutor,
    said once."""
    from rclpy.executors import SingleThreadedExecutor

    from uesf_policy_node.ros import ros_main

    said: list[str] = []
    if ros_main.events_executor_class() is not None:
        ex = ros_main.make_executor("events", context=rclpy_node.context, log=said.append)
        assert not isinstance(ex, SingleThreadedExecutor) and said == []
        ex.shutdown()
    monkeypatch.setattr(ros_main, "events_executor_class", lambda: None)
    ex = ros_main.make_executor("events", context=rclpy_node.context, log=said.append)
    assert isinstance(ex, SingleThreadedExecutor)
    assert len(said) == 1 and "no EventsExecutor" in said[0]
    ex.shutdown()
    with pytest.raises(ValueError, match="executor must be one of"):
        ros_main.make_executor("multi_threaded", context=rclpy_node.context)
