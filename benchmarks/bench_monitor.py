"""Collision-monitor latency: the core on real simulated scans, and scan -> command over DDS.

    source ros2_ws/install/setup.bash
    python benchmarks/bench_monitor.py [--scans 500] [--trials 200]

1. Core: ``points_from_scan`` + ``CollisionMonitor.process`` (the shipped zones of
   config/collision_monitor.yaml) on 720-beam scans cast by scan.py in a generated
   multi-person apartment while the robot turns; p50 / p99 per scan.
2. Over DDS: ``ros2 run uesf_policy_node collision_monitor`` as a process; the
   test side publishes a LaserScan with an obstacle in the stop zone while
   commands stream on cmd_vel_in every 2 ms, and times scan publish -> the
   first stop command's arrival (alternating with a clear scan, so every trial
   changes the answer); p50 / p99.  At a 10 Hz command rate add the wait for
   the next command (up to 100 ms), as for Nav2's monitor.
Goal (issue 15): scan to command under 5 ms p99.  Figures are printed, never asserted.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import threading
import time
from pathlib import Path

os.environ.setdefault("ROS_DOMAIN_ID", str(10 + os.getpid() % 90))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("MUJOCO_GL", "egl")

REPO = Path(__file__).resolve().parents[1]
PARAMS = REPO / "src/uesf_bringup/config/collision_monitor.yaml"
READY_TIMEOUT_S = 60.0
BEAMS = 720
# DDS trials: commands stream this often, so the latency measured is the scan's own
# path (subscription, points, zones, publish), not the wait for the next command.
COMMAND_PERIOD_S = 0.002


def percentile(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(round(q / 100.0 * (len(s) - 1))))]


def bench_core(n: int) -> list[float]:
    from uesf_policy_node.collision_monitor import CollisionMonitor, load_params_file, points_from_scan
    from uesf_sim_bridge.task.episodes import build_world, generate_episode
    from uesf_sim_bridge.world.scan import LaserScanner

    world = build_world(generate_episode("test", "multi", 0))
    scanner = LaserScanner(world)
    cfg = scanner.config
    monitor = CollisionMonitor(load_params_file(PARAMS))
    scans = []
    for _ in range(50):                                   # 50 distinct scans while turning
        scans.append(scanner.scan())
        world.step(0.0, 1.0)
    ms = []
    for k in range(n):
        t0 = time.perf_counter()
        pts = points_from_scan(scans[k % len(scans)], cfg.angle_min, cfg.angle_increment,
                               cfg.range_min, cfg.range_max)
        monitor.update_scan(pts, k * 0.1)
        monitor.process(0.8, 0.5, k * 0.1)
        ms.append((time.perf_counter() - t0) * 1e3)
    return ms


def bench_dds(trials: int) -> list[float]:
    import rclpy
    from geometry_msgs.msg import Twist
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import LaserScan
    from std_msgs.msg import String

    from uesf_bringup.demo import Child, ros2_exe

    ros2 = ros2_exe()
    child = Child([ros2, "run", "uesf_policy_node", "collision_monitor", "--ros-args",
                   "--params-file", str(PARAMS), "-p", "source_timeout:=5.0",
                   "-p", "cmd_vel_in_timeout:=5.0"], "[monitor] ", echo=False)
    rclpy.init()
    node = rclpy.create_node("bench_monitor")
    got = threading.Event()
    arrivals: list[tuple[float, float]] = []              # (time, v) of every output

    def on_cmd(msg):
        arrivals.append((time.perf_counter(), msg.linear.x))
        got.set()

    node.create_subscription(Twist, "/cmd_vel", on_cmd, 10)
    node.create_subscription(String, "/collision_monitor_state", lambda m: None, 10)
    scan_pub = node.create_publisher(LaserScan, "/scan", 10)
    cmd_pub = node.create_publisher(Twist, "/cmd_vel_in", 10)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    spin = threading.Thread(target=ex.spin, daemon=True)
    spin.start()

    def scan(wall: float) -> LaserScan:
        msg = LaserScan(angle_min=-math.pi, angle_increment=2 * math.pi / BEAMS, range_min=0.05,
                        range_max=12.0, scan_time=0.1)
        msg.header.frame_id = "base_link"
        msg.header.stamp = node.get_clock().now().to_msg()
        msg.angle_max = msg.angle_min + (BEAMS - 1) * msg.angle_increment
        msg.ranges = [wall / math.cos(msg.angle_min + k * msg.angle_increment)
                      if math.cos(msg.angle_min + k * msg.angle_increment) > 0.05 else math.inf
                      for k in range(BEAMS)]
        return msg

    try:
        deadline = time.monotonic() + READY_TIMEOUT_S
        while (node.count_subscribers("/cmd_vel_in") == 0 or node.count_subscribers("/scan") == 0
               or node.count_publishers("/cmd_vel") == 0) and time.monotonic() < deadline:
            time.sleep(0.05)
        near, clear = scan(0.3), scan(5.0)
        cmd = Twist()
        cmd.linear.x = 0.5
        lat = []
        for k in range(trials + 10):                     # 10 warm-up trials
            stop = k % 2 == 0
            msg = near if stop else clear
            msg.header.stamp = node.get_clock().now().to_msg()
            got.clear()
            n0 = len(arrivals)
            t0 = time.perf_counter()
            scan_pub.publish(msg)
            want = 0.0 if stop else 0.5
            while time.perf_counter() - t0 < 2.0:
                cmd_pub.publish(cmd)                     # commands stream every COMMAND_PERIOD_S
                got.wait(COMMAND_PERIOD_S)
                got.clear()
                hit = [t for t, v in arrivals[n0:] if abs(v - want) < 1e-9]
                if hit:
                    if k >= 10:
                        lat.append((hit[0] - t0) * 1e3)
                    break
            time.sleep(0.02)
        return lat
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
        child.stop()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scans", type=int, default=500, help="core: scans processed")
    p.add_argument("--trials", type=int, default=200, help="DDS: scan -> command trials")
    p.add_argument("--json", help="also write the figures here")
    a = p.parse_args(argv)
    core = bench_core(a.scans)
    print(f"core (720 beams, shipped zones, 1 process): p50 {statistics.median(core):.3f} ms  "
          f"p99 {percentile(core, 99):.3f} ms  max {max(core):.3f} ms  (n={len(core)})")
    dds = bench_dds(a.trials)
    if dds:
        print(f"scan -> command over DDS (monitor process): p50 {statistics.median(dds):.2f} ms  "
              f"p99 {percentile(dds, 99):.2f} ms  max {max(dds):.2f} ms  (n={len(dds)} of "
              f"{a.trials} trials answered)")
    else:
        print("scan -> command over DDS: no trial answered (see the monitor's log)")
    print(f"load average {os.getloadavg()[0]:.1f} (2-core CPU)")
    if a.json:
        Path(a.json).write_text(json.dumps({"core_ms": core, "dds_ms": dds}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
