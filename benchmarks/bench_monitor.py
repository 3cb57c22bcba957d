"""Collision-monitor latency: the core on real simulated scans, and scan -> command over DDS.

    source ros2_ws/install/setup.bash
    python benchmarks/bench_monitor.py [--scans 500] [--trials 200] [--executors events,single_threaded]

1. Core: ``points_from_scan`` + ``CollisionMonitor.process`` (the shipped zones of
   config/collision_monitor.yaml) on 720-beam scans cast by scan.py in a generated
   multi-person apartment while the robot turns; p50 / p99 per scan (with its first
   command) and per further command on the same scan.
2. Over DDS: one ``ros2 run uesf_policy_node collision_monitor`` process per value
   of its ``executor`` parameter, side by side on their own topics, trials
   interleaved (so the machine's load hits each alike).  A trial publishes a
   LaserScan with an obstacle in the stop zone (alternating with a clear one, so
   every trial changes the answer) while commands stream on cmd_vel_in every 2 ms,
   and times scan publish -> the first answer that reflects it: when the monitor
   published it (its DDS source stamp), when it reached the bench's DDS reader (its
   received stamp), and in the bench's callback (after the bench's own executor);
   likewise one command in -> its output.  p50 / p99.  At a 10 Hz command rate add
   the wait for the next command (up to 100 ms), as for Nav2's monitor.
Goal (issue 15): scan to command under 5 ms p99.  Figures are printed, never asserted.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import statistics
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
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
CMD_V = 0.5
WARMUP_TRIALS = 10
PAUSE_S = 0.01           # between one trial's steps, so they do not overlap
STOP_TIMEOUT_S = 15.0    # SIGINT -> exit, then SIGKILL
ANSWER_TIMEOUT_NS = 2_000_000_000
# Each output's three times (Arrival): the monitor's publish (its DDS source stamp), the
# bench's DDS reader (received stamp), the bench's callback (after its executor's share).
TIMES = ("sent", "received", "callback")
TIME_LABELS = {"sent": "published by the monitor", "received": "on the bench's DDS reader",
               "callback": "in the bench's callback"}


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
    per_scan, per_command = [], []
    for k in range(n):
        t0 = time.perf_counter()
        pts = points_from_scan(scans[k % len(scans)], cfg.angle_min, cfg.angle_increment,
                               cfg.range_min, cfg.range_max)
        monitor.update_scan(pts, k * 0.1)
        monitor.process(0.8, 0.5, k * 0.1)
        t1 = time.perf_counter()
        monitor.process(0.7, 0.4, k * 0.1)                # the next command, same scan
        per_scan.append((t1 - t0) * 1e3)
        per_command.append((time.perf_counter() - t1) * 1e3)
    return per_scan, per_command


@dataclass
class Arrival:
    """One output of the monitor: when it was published (the monitor's DDS source time
    stamp), reached the bench's DDS reader, reached the bench's callback; and its v."""

    sent: float
    received: float
    callback: float
    v: float

    def since(self, t0_ns: int) -> Arrival:
        """The three times relative to ``t0_ns`` (time.time_ns, the clock of DDS's stamps), ms."""
        return Arrival(*((t - t0_ns) * 1e-6 for t in (self.sent, self.received, self.callback)),
                       self.v)


class MonitorUnderTest:
    """One ``collision_monitor`` process on its own topics (``/bench_<tag>/...``) and the
    bench's ends of them: a scan and a command publisher, a recorder of its outputs."""

    def __init__(self, node, ros2: str, params: Path, executor: str, log_dir: Path):
        from geometry_msgs.msg import Twist
        from sensor_msgs.msg import LaserScan
        from std_msgs.msg import String

        self.executor = executor
        ns = f"/bench_{executor}"
        topics = {"scan.topic": f"{ns}/scan", "cmd_vel_in_topic": f"{ns}/cmd_vel_in",
                  "cmd_vel_out_topic": f"{ns}/cmd_vel", "state_topic": f"{ns}/state"}
        overrides = [a for k, v in topics.items() for a in ("-p", f"{k}:={v}")]
        self.log = log_dir / f"monitor_{executor}.log"
        with self.log.open("w") as out:
            self.child = subprocess.Popen(
                [ros2, "run", "uesf_policy_node", "collision_monitor",
                 "--ros-args", "-r", f"__node:=collision_monitor_{executor}",
                 "--params-file", str(params), "-p", "source_timeout:=5.0",
                 "-p", "cmd_vel_in_timeout:=5.0", "-p", f"executor:={executor}", *overrides],
                stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        self.node, self.topics = node, topics
        self.got = threading.Event()
        self.arrivals: list[Arrival] = []                  # every output
        node.create_subscription(Twist, topics["cmd_vel_out_topic"], self._on_cmd, 10)
        # the state is subscribed to as diagnostics would be: the monitor publishes it for real
        node.create_subscription(String, topics["state_topic"], lambda m: None, 10)
        self.scan_pub = node.create_publisher(LaserScan, topics["scan.topic"], 10)
        self.cmd_pub = node.create_publisher(Twist, topics["cmd_vel_in_topic"], 10)
        self.cmd = Twist()
        self.cmd.linear.x = CMD_V

    def _on_cmd(self, msg, info) -> None:
        self.arrivals.append(Arrival(info["source_timestamp"], info["received_timestamp"],
                                     time.time_ns(), msg.linear.x))
        self.got.set()

    def ready(self) -> bool:
        n = self.node
        return (n.count_subscribers(self.topics["cmd_vel_in_topic"]) > 0
                and n.count_subscribers(self.topics["scan.topic"]) > 0
                and n.count_publishers(self.topics["cmd_vel_out_topic"]) > 0)

    def scan_to_command(self, msg, want: float) -> tuple[Arrival, int] | None:
        """Publish ``msg``, stream commands; (the first output equal to ``want``, its times
        made relative to the scan's publish [ms], and the outputs before it), or None if
        none within 2 s."""
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self.got.clear()
        n0 = len(self.arrivals)
        t0 = time.time_ns()
        self.scan_pub.publish(msg)
        while time.time_ns() - t0 < ANSWER_TIMEOUT_NS:
            self.cmd_pub.publish(self.cmd)                # commands stream every COMMAND_PERIOD_S
            self.got.wait(COMMAND_PERIOD_S)
            self.got.clear()
            out = self.arrivals[n0:]
            hit = [i for i, a in enumerate(out) if abs(a.v - want) < 1e-9]
            if hit:
                return out[hit[0]].since(t0), hit[0]
        return None

    def round_trip(self) -> Arrival | None:
        """One command in, its output back (the scan unchanged), times relative to the
        command's publish [ms]; None if none within 2 s."""
        self.got.clear()
        n0 = len(self.arrivals)
        t0 = time.time_ns()
        self.cmd_pub.publish(self.cmd)
        if not self.got.wait(ANSWER_TIMEOUT_NS * 1e-9) or len(self.arrivals) <= n0:
            return None
        return self.arrivals[n0].since(t0)

    def stop(self) -> None:
        """SIGINT (only this child, by pid), SIGKILL if it hangs; its log if it failed."""
        if self.child.poll() is None:
            self.child.send_signal(signal.SIGINT)
            try:
                self.child.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.child.kill()
                self.child.wait()
        if self.child.returncode != 0:
            print(f"monitor ({self.executor}) exited {self.child.returncode}:\n{self.log.read_text()}")


def wildcard_params(path: Path, out_dir: Path) -> Path:
    """The shipped file with its section under ``/**``, so nodes renamed per variant read it."""
    import yaml

    section = yaml.safe_load(path.read_text())["collision_monitor"]["ros__parameters"]
    out = out_dir / "collision_monitor.yaml"
    out.write_text(yaml.safe_dump({"/**": {"ros__parameters": section}}))
    return out


def bench_dds(trials: int, executors: list[str]) -> dict[str, dict]:
    """Per monitor executor: scan -> command [ms], outputs before the answer, command round
    trip [ms].  The monitors run side by side; trials alternate between them."""
    import tempfile

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import LaserScan

    ros2 = shutil.which("ros2")
    if ros2 is None:
        raise SystemExit("`ros2` is not on PATH: source ros2_ws/install/setup.bash first")
    rclpy.init()
    node = rclpy.create_node("bench_monitor")
    tmp = tempfile.TemporaryDirectory()
    params = wildcard_params(PARAMS, Path(tmp.name))
    monitors = [MonitorUnderTest(node, ros2, params, kind, Path(tmp.name)) for kind in executors]
    # The bench's side on the SingleThreadedExecutor: rclpy 7.1.6's EventsExecutor, spun in a
    # thread while this one publishes, hung here (no answers, then a hang in shutdown).  Its
    # share is measured apart: every output's DDS stamps (Arrival) say when it was sent and
    # received, before this executor's wake-up and callback.
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    spin = threading.Thread(target=ex.spin, daemon=True)
    spin.start()

    def scan(wall: float) -> LaserScan:
        msg = LaserScan(angle_min=-math.pi, angle_increment=2 * math.pi / BEAMS, range_min=0.05,
                        range_max=12.0, scan_time=0.1)
        msg.header.frame_id = "base_link"
        msg.angle_max = msg.angle_min + (BEAMS - 1) * msg.angle_increment
        msg.ranges = [wall / math.cos(msg.angle_min + k * msg.angle_increment)
                      if math.cos(msg.angle_min + k * msg.angle_increment) > 0.05 else math.inf
                      for k in range(BEAMS)]
        return msg

    figures = {m.executor: {**{f"{what}_{t}_ms": [] for what in ("scan_to_cmd", "round_trip")
                               for t in TIMES}, "stale_outputs": []}
               for m in monitors}
    try:
        deadline = time.monotonic() + READY_TIMEOUT_S
        while not all(m.ready() for m in monitors) and time.monotonic() < deadline:
            time.sleep(0.05)
        near, clear = scan(0.3), scan(5.0)
        for k in range(trials + WARMUP_TRIALS):
            stop = k % 2 == 0                             # every trial changes the answer
            for m in (monitors if k % 4 < 2 else monitors[::-1]):   # neither always goes first
                got = m.scan_to_command(near if stop else clear, 0.0 if stop else CMD_V)
                time.sleep(PAUSE_S)
                rt = m.round_trip()
                time.sleep(PAUSE_S)
                if k < WARMUP_TRIALS:
                    continue
                fig = figures[m.executor]
                if got is not None:
                    fig["stale_outputs"].append(got[1])
                for what, arrival in (("scan_to_cmd", got and got[0]), ("round_trip", rt)):
                    for t in TIMES if arrival else ():
                        fig[f"{what}_{t}_ms"].append(getattr(arrival, t))
        return figures
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
        for m in monitors:
            m.stop()
        tmp.cleanup()


def summary(xs: list[float], unit: str = "ms", digits: int = 2) -> str:
    if not xs:
        return "no answer"
    f = f"{{:.{digits}f}}"
    return (f"p50 {f.format(statistics.median(xs))} {unit}  p99 {f.format(percentile(xs, 99))} {unit}  "
            f"max {f.format(max(xs))} {unit}  (n={len(xs)})")


def main(argv: list[str] | None = None) -> int:
    from uesf_policy_node.ros.ros_main import EXECUTOR_KINDS

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scans", type=int, default=500, help="core: scans processed")
    p.add_argument("--trials", type=int, default=200, help="DDS: scan -> command trials per monitor")
    p.add_argument("--executors", default=",".join(EXECUTOR_KINDS),
                   help="DDS: the monitors' executor parameter, one monitor process each, "
                        "trials interleaved (comma-separated)")
    p.add_argument("--json", help="also write the figures here")
    a = p.parse_args(argv)
    executors = [e for e in a.executors.split(",") if e]
    unknown = sorted(set(executors) - set(EXECUTOR_KINDS))
    if unknown or not executors:
        p.error(f"--executors: one or more of {', '.join(EXECUTOR_KINDS)}, got {a.executors!r}")
    load = [os.getloadavg()[0]]
    core, core_cmd = bench_core(a.scans)
    print(f"core (720 beams, shipped zones, 1 process): scan + its first command "
          f"{summary(core, digits=3)}; a further command on the same scan {summary(core_cmd, digits=3)}")
    dds = bench_dds(a.trials, executors)
    load.append(os.getloadavg()[0])
    for kind, fig in dds.items():
        stale = fig["stale_outputs"]
        print(f"monitor executor {kind}; outputs still on the "
              f"old scan before the answer: mean {statistics.fmean(stale) if stale else 0:.2f}")
        for what, label in (("scan_to_cmd", "scan -> command"), ("round_trip", "command in -> out")):
            for t in TIMES:
                print(f"  {label:17s} {TIME_LABELS[t]:26s} {summary(fig[f'{what}_{t}_ms'])}")
    print(f"load average {load[0]:.1f} at start, {load[1]:.1f} at end (2-core CPU)")
    if a.json:
        Path(a.json).write_text(json.dumps({"core_ms": core, "core_command_ms": core_cmd, "dds": dds, "load": load}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
