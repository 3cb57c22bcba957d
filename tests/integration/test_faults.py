"""Faults of the whole stack over real DDS: a realtime bridge, the policy node and
the collision monitor as processes (the sim --safety graph).

- the policy node SIGKILLed mid-episode: the monitor holds zero on its input
  timeout and the base stops;
- the policy node restarted: it picks the latched instruction up again and the
  commands flow through the monitor again.
(The scan stopping and malformed scans: tests/integration/test_collision_monitor_node.py.)
"""
from __future__ import annotations

import json
import signal
import threading
import time

import pytest

from helpers import Proc

pytestmark = [pytest.mark.ros, pytest.mark.sim, pytest.mark.slow]

READY_TIMEOUT_S = 180.0         # model load on a busy 2-core CPU
WAIT_S = 20.0
# After the restart: DDS discovery of the new node and its first forward pass, which take
# longer while other tests (a second pytest-xdist worker) load the CPU.
RESTART_WAIT_S = 60.0
CONFIG = "src/uesf_bringup/config"
EPISODES = ",".join(f"test-single-{i:04d}" for i in range(8))


class Graph:
    """The test side: records the monitor's state, /cmd_vel, /odom and the policy's phase."""

    def __init__(self, node):
        from geometry_msgs.msg import Twist
        from nav_msgs.msg import Odometry
        from rclpy.executors import SingleThreadedExecutor
        from std_msgs.msg import String

        self.lock = threading.Lock()
        self.msgs: dict[str, list] = {"state": [], "cmd": [], "odom": [], "phase": []}
        for key, typ, topic, conv in (
                ("state", String, "/collision_monitor_state", lambda m: json.loads(m.data)),
                ("cmd", Twist, "/cmd_vel", lambda m: (m.linear.x, m.angular.z)),
                ("odom", Odometry, "/odom", lambda m: (m.twist.twist.linear.x,
                                                      m.twist.twist.angular.z)),
                ("phase", String, "/uesf/phase", lambda m: m.data)):
            node.create_subscription(typ, topic, self._keep(key, conv), 50)
        self.ex = SingleThreadedExecutor(context=node.context)
        self.ex.add_node(node)
        self.thread = threading.Thread(target=self.ex.spin, daemon=True)
        self.thread.start()

    def _keep(self, key, conv):
        def cb(msg):
            with self.lock:
                self.msgs[key].append((time.monotonic(), conv(msg)))
        return cb

    def since(self, key, t0):
        with self.lock:
            return [v for t, v in self.msgs[key] if t >= t0]

    def wait(self, key, pred, timeout, t0=None):
        t0 = time.monotonic() if t0 is None else t0
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(pred(v) for v in self.since(key, t0)):
                return True
            time.sleep(0.05)
        return False

    def close(self):
        self.ex.shutdown()
        self.thread.join(5)


def _policy(ros2_cmd, repo_root, tmp_path, name):
    return Proc([ros2_cmd, "run", "uesf_policy_node", "policy", "--ros-args", "--params-file",
                 str(repo_root / CONFIG / "policy.yaml"), "-r", "/cmd_vel:=/cmd_vel_in"],
                tmp_path / f"{name}.log")


def test_policy_killed_then_restarted(rclpy_node, spawn, ros2_cmd, repo_root, tmp_path):
    graph = Graph(rclpy_node)
    try:
        spawn([ros2_cmd, "run", "uesf_policy_node", "collision_monitor", "--ros-args",
               "--params-file", str(repo_root / CONFIG / "collision_monitor.yaml"),
               "-p", "use_sim_time:=true", "-p", "cmd_vel_in_topic:=/cmd_vel_in"], "monitor")
        # Realtime: the world runs from the bridge's start, and an episode ends when the seek budget
        # (50 s) runs out, after which an idle bridge publishes no images.  A model load on a busy
        # CPU can take longer than that, so the bridge is given episodes enough for the whole test.
        bridge = spawn([ros2_cmd, "run", "uesf_sim_bridge", "bridge", "--ros-args",
                        "-p", "mode:=realtime", "-p", "exit_on_done:=false",
                        "-p", f"episode_ids:={EPISODES}"], "bridge")
        policy = _policy(ros2_cmd, repo_root, tmp_path, "policy")
        assert policy.wait_for("uesf_policy ready", READY_TIMEOUT_S), policy.output()
        # the policy drives through the monitor: states that answer real input
        assert graph.wait("state", lambda s: s["polygon"] != "no_input", WAIT_S), bridge.output()
        assert graph.wait("phase", lambda p: p in ("seek", "follow", "unknown"), WAIT_S)

        # SIGKILL: no zero from the policy; the monitor holds zero on its input timeout
        policy.stop(signal.SIGKILL)
        t_kill = time.monotonic()
        assert graph.wait("state", lambda s: s["polygon"] == "no_input", WAIT_S, t0=t_kill)
        time.sleep(1.5)
        t_held = time.monotonic()
        time.sleep(1.0)
        held = graph.since("state", t_held)
        assert held and all(s["polygon"] == "no_input" and s["v"] == 0.0 for s in held)
        assert all(c == (0.0, 0.0) for c in graph.since("cmd", t_held))
        # ... and the base is still (odometry measures the achieved velocity)
        odom = graph.since("odom", t_held)
        assert odom and all(abs(v) < 0.02 and abs(w) < 0.05 for v, w in odom)

        # restarted: the latched instruction starts it again, commands flow again
        t_restart = time.monotonic()
        policy2 = _policy(ros2_cmd, repo_root, tmp_path, "policy2")
        try:
            assert policy2.wait_for("uesf_policy ready", READY_TIMEOUT_S), policy2.output()
            assert graph.wait("phase", lambda p: p in ("seek", "follow", "unknown"), RESTART_WAIT_S,
                              t0=t_restart), policy2.output() + bridge.output()
            assert graph.wait("state", lambda s: s["polygon"] != "no_input", RESTART_WAIT_S,
                              t0=t_restart)
        finally:
            policy2.stop()
        assert bridge.popen.poll() is None
    finally:
        graph.close()
