"""Bridge figures (prints them; not a test).

1. Lockstep throughput over DDS: `ros2 run uesf_sim_bridge bridge` in lockstep,
   answered at once by a responder node in this process, at 128x128 and
   640x480: control steps per wall second (render + publish + DDS round trip).
2. Realtime pacing: achieved step rate of the bridge in realtime mode at
   640x480 (goal: the 10 Hz control rate).
3. `bench --ros` against the in-process runner with the shipped checkpoint on
   the same short episodes: wall seconds per step of each, and whether the
   per-episode metrics agree.

    python benchmarks/bench_bridge.py [--steps 200] [--episodes 2]
"""
from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("ROS_DOMAIN_ID", str(10 + os.getpid() % 90))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("MUJOCO_GL", "egl")

NS_PER_S = 1_000_000_000


def _bridge(ros2: str, log: Path, **params) -> subprocess.Popen:
    args = [ros2, "run", "uesf_sim_bridge", "bridge", "--ros-args"]
    for k, v in params.items():
        args += ["-p", f"{k}:={'true' if v is True else 'false' if v is False else v}"]
    return subprocess.Popen(args, stdout=open(log, "wb"), stderr=subprocess.STDOUT,
                            start_new_session=True)


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()


def lockstep_rate(ros2: str, width: int, height: int, steps: int, work: Path) -> float:
    """Steps per wall second of a lockstep bridge answered instantly over DDS."""
    import rclpy
    from geometry_msgs.msg import Twist
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image

    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("bench_bridge_responder", context=ctx)
    pub = node.create_publisher(Twist, "/cmd_vel", 10)
    times: list[float] = []

    def on_image(_msg):
        times.append(time.perf_counter())
        cmd = Twist()
        cmd.linear.x, cmd.angular.z = 0.3, 0.5
        pub.publish(cmd)

    node.create_subscription(Image, "/camera/image_raw", on_image, qos_profile_sensor_data)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    proc = _bridge(ros2, work / f"lockstep_{width}x{height}.log", mode="lockstep",
                   image_width=width, image_height=height, seek_budget=steps + 1,
                   follow_steps=1)
    try:
        deadline = time.monotonic() + 120 + steps
        while len(times) < steps + 1 and proc.poll() is None and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.1)
    finally:
        _stop(proc)
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    if len(times) < 10:
        raise SystemExit(f"lockstep {width}x{height}: only {len(times)} frames; "
                         f"see {work}/lockstep_{width}x{height}.log")
    return (len(times) - 1) / (times[-1] - times[0])


def realtime_rate(ros2: str, width: int, height: int, seconds: float, work: Path) -> float:
    """Achieved physics steps per wall second of a realtime bridge (from /clock)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rosgraph_msgs.msg import Clock

    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("bench_bridge_clock", context=ctx)
    ticks: list[tuple[float, int]] = []
    node.create_subscription(
        Clock, "/clock",
        lambda m: ticks.append((time.perf_counter(), m.clock.sec * NS_PER_S + m.clock.nanosec)), 10)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    proc = _bridge(ros2, work / f"realtime_{width}x{height}.log", mode="realtime",
                   image_width=width, image_height=height)
    try:
        deadline = time.monotonic() + 120
        while not ticks and time.monotonic() < deadline and proc.poll() is None:
            ex.spin_once(timeout_sec=0.1)
        end = time.monotonic() + seconds
        while time.monotonic() < end and proc.poll() is None:
            ex.spin_once(timeout_sec=0.1)
    finally:
        _stop(proc)
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    if len(ticks) < 2:
        raise SystemExit(f"realtime {width}x{height}: no clock; see the log in {work}")
    (w0, _), (w1, _) = ticks[0], ticks[-1]
    return (len(ticks) - 1) / (w1 - w0)


def ros_vs_in_process(n_episodes: int, seek_budget: int, work: Path) -> None:
    from uesf_sim_bridge.cli import bench
    from uesf_sim_bridge.ros import ros_runner
    from uesf_sim_bridge.task.episodes import episode_list
    from uesf_sim_bridge.task.metrics import EpisodeLimitsConfig

    specs = episode_list("test", "single", n_episodes)
    policy = bench.make_policy("default")
    opts = bench.BenchConfig(image_size=(policy.image_size, policy.image_size),
                             limits=EpisodeLimitsConfig(seek_budget=seek_budget))
    t0 = time.perf_counter()
    local = bench.run_in_process(specs, policy, opts, progress=False)
    t_local = time.perf_counter() - t0
    cfg = ros_runner.RosRunConfig(image_size=opts.image_size, seek_budget=seek_budget,
                                  log_dir=str(work / "ros_run"))
    t0 = time.perf_counter()
    remote = ros_runner.run_episodes_ros(specs, cfg)
    t_ros = time.perf_counter() - t0
    steps = sum(r["steps"] for r in local)
    same = all({k: v for k, v in a.items() if k != "wall_s"} == {k: v for k, v in b.items()
                                                                  if k != "wall_s"}
               for a, b in zip(local, remote))
    ros_steps_s = sum(r["wall_s"] for r in remote)
    print(f"bench in-process: {n_episodes} episodes, {steps} steps in {t_local:.1f} s "
          f"({1000 * t_local / steps:.1f} ms/step)")
    print(f"bench --ros:      the same in {t_ros:.1f} s including node start-up "
          f"({1000 * ros_steps_s / steps:.1f} ms/step inside the episodes)")
    print(f"per-episode metrics identical (all fields but wall_s): {same}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=200, help="lockstep steps per image size")
    ap.add_argument("--realtime-s", type=float, default=10.0, help="realtime measuring window")
    ap.add_argument("--episodes", type=int, default=2, help="episodes for the --ros comparison")
    ap.add_argument("--seek-budget", type=int, default=100, help="steps per episode there")
    args = ap.parse_args(argv)
    ros2 = shutil.which("ros2")
    if ros2 is None:
        raise SystemExit("ros2 not on PATH: source ros2_ws/install/setup.bash first")
    with tempfile.TemporaryDirectory(prefix="bench_bridge_") as tmp:
        work = Path(tmp)
        for w, h in ((128, 128), (640, 480)):
            rate = lockstep_rate(ros2, w, h, args.steps, work)
            print(f"lockstep {w}x{h}: {rate:.1f} steps/s over DDS (instant responder, "
                  f"{args.steps} steps)")
        rate = realtime_rate(ros2, 640, 480, args.realtime_s, work)
        print(f"realtime 640x480: {rate:.2f} steps/s achieved (target 10.00)")
        ros_vs_in_process(args.episodes, args.seek_budget, work)
    return 0


if __name__ == "__main__":
    sys.exit(main())
