"""`ros2 run uesf_bringup sim --safety`: the collision monitor between the policy
and the bridge, as real processes over real DDS; still exactly one node
publishes /cmd_vel, and the episode runs to its end through the monitor."""
from __future__ import annotations

import shutil
import threading
import time

import pytest

pytestmark = [pytest.mark.ros, pytest.mark.sim]

SEEK_BUDGET, FOLLOW_STEPS = 12, 5
UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"


def test_safety_puts_the_monitor_between_policy_and_base(rclpy_node, tmp_path):
    from uesf_bringup.sim import SimConfig, run

    assert shutil.which("ros2"), "source ros2_ws/install/setup.bash first"
    publishers: dict[str, set] = {"/cmd_vel": set(), "/cmd_vel_in": set()}
    most = {"/cmd_vel": 0, "/cmd_vel_in": 0}       # publishers seen at once
    stop = threading.Event()

    def watch_graph():
        while not stop.is_set():
            for topic, names in publishers.items():
                infos = rclpy_node.get_publishers_info_by_topic(topic)
                most[topic] = max(most[topic], len(infos))
                # an endpoint discovered before its node's name reads _NODE_NAME_UNKNOWN_
                names.update(i.node_name for i in infos if i.node_name != UNKNOWN_NODE)
            time.sleep(0.05)

    watcher = threading.Thread(target=watch_graph, daemon=True)
    watcher.start()
    try:
        events = run(SimConfig(episodes=["test-single-0001"], seek_budget=SEEK_BUDGET,
                               follow_steps=FOLLOW_STEPS, log_dir=tmp_path, safety=True,
                               quiet=True), out=lambda *_: None)
    finally:
        stop.set()
        watcher.join(5)
    # the lockstep episode ran to its end: every step was answered through the monitor
    assert [e["episode_id"] for e in events] == ["test-single-0001"]
    assert events[0]["metrics"]["steps"] >= 1
    # the graph: policy -> /cmd_vel_in -> monitor -> /cmd_vel, nobody else on /cmd_vel
    assert publishers["/cmd_vel"] == {"collision_monitor"} and most["/cmd_vel"] == 1
    assert publishers["/cmd_vel_in"] == {"uesf_policy"} and most["/cmd_vel_in"] == 1
    log = (tmp_path / "monitor.log").read_text()
    assert "/cmd_vel_in -> /cmd_vel" in log
    assert "shutdown: published zero velocity" in log
