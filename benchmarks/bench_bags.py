"""Bag figures (prints them; not a test).

1. Recorder under load: a 30 Hz 640x480 rgb8 camera over DDS for --seconds
   (default 60) into `ros2 run uesf_bringup record`; prints frames published,
   recorded, dropped by the recorder's queue, lost in DDS, and MB per minute.
2. Episode bags: size per minute of episode for the bags in bags/ (or --bags).
3. Replay throughput: replay_check on those bags, as a multiple of real time.

    python benchmarks/bench_bags.py [--seconds 60] [--skip-recorder] [--bags DIR ...]
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CAMERA_HZ = 30.0
WIDTH, HEIGHT = 640, 480


def _publish_camera(seconds: float, reliable: bool) -> tuple[int, float, int]:
    """Publish the 30 Hz camera for `seconds`; (frames, elapsed s, late frames)."""
    import numpy as np
    import rclpy
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image
    rclpy.init()
    node = rclpy.create_node("bench_bags_camera")
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    qos = (QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE) if reliable
           else qos_profile_sensor_data)
    pub = node.create_publisher(Image, "/camera/image_raw", qos)
    deadline = time.monotonic() + 60
    while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    rng = np.random.default_rng(0)
    # A few distinct frames (noise does not compress, like a real camera's worst case).
    frames = [rng.integers(0, 255, (HEIGHT, WIDTH, 3), dtype=np.uint8).tobytes() for _ in range(8)]
    msg = Image(height=HEIGHT, width=WIDTH, encoding="rgb8", step=3 * WIDTH)
    n = int(seconds * CAMERA_HZ)
    t0 = time.monotonic()
    late = 0
    for i in range(n):
        due = t0 + i / CAMERA_HZ
        wait = due - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        elif wait < -1.0 / CAMERA_HZ:
            late += 1
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(i * 1e9 / CAMERA_HZ), 10**9)
        msg.header.frame_id = str(i)
        msg.data = frames[i % len(frames)]
        pub.publish(msg)
    elapsed = time.monotonic() - t0
    time.sleep(1.0)
    node.destroy_node()
    rclpy.try_shutdown()
    return n, elapsed, late


def bench_recorder(seconds: float, reliable: bool, shm: bool = False) -> None:
    from uesf_bringup.bags import BagReader

    if shm:
        # The bridge's Fast DDS profile (16 MiB shared-memory segment): 640x480
        # frames then travel through shared memory instead of UDP fragments.
        from uesf_sim_bridge.ros.bridge_node import use_bridge_fastdds_profile
        use_bridge_fastdds_profile()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_DOMAIN_ID", str(10 + os.getpid() % 90))
    tmp = Path(tempfile.mkdtemp(prefix="bench_bags_"))
    bag = tmp / "camera"
    log = open(tmp / "record.log", "wb")
    rec = subprocess.Popen([shutil.which("ros2"), "run", "uesf_bringup", "record", "--out",
                            str(bag), "--topics", "/camera/image_raw"],
                           stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        n, elapsed, late = _publish_camera(seconds, reliable)
    finally:
        if rec.poll() is None:
            os.killpg(rec.pid, signal.SIGINT)
            rec.wait(60)
        log.close()
    text = (tmp / "record.log").read_text()
    m = re.search(r"(\d+) messages written, (\d+) dropped", text)
    written, dropped = (int(m.group(1)), int(m.group(2))) if m else (-1, -1)
    with BagReader(bag) as r:
        recorded = r.counts.get("/camera/image_raw", 0)
    size_mb = sum(f.stat().st_size for f in bag.iterdir()) / 2**20
    print(f"recorder ({'reliable' if reliable else 'best-effort'} camera"
          f"{', 16 MiB SHM profile' if shm else ''}): {n} frames {WIDTH}x{HEIGHT} rgb8 "
          f"published at {n / elapsed:.1f} Hz over "
          f"{elapsed:.1f} s ({late} published late); recorded {recorded}, dropped by the "
          f"recorder queue {dropped}, lost before the recorder (in DDS) "
          f"{n - recorded - max(dropped, 0)}; bag {size_mb:.0f} MB = "
          f"{size_mb / (elapsed / 60):.0f} MB per minute")
    shutil.rmtree(tmp, ignore_errors=True)


def bench_episode_bags(bags: list[Path]) -> None:
    from uesf_bringup.bags import BagReader
    if not bags:
        print("episode bags: none found (record them: see bags/README.md)")
        return
    for bag in bags:
        with BagReader(bag) as r:
            minutes = r.duration_ns / 1e9 / 60
            frames = r.counts.get("/camera/image_raw", 0)
            # One ground-truth pose per control step (dt = 0.1 s), camera or not.
            steps = r.counts.get("/uesf/ground_truth/robot", frames)
            sim_minutes = steps * 0.1 / 60
        size_mb = sum(f.stat().st_size for f in bag.iterdir()) / 2**20
        print(f"episode bag {bag.name}: {size_mb:.1f} MB, {frames} frames = "
              f"{sim_minutes * 60:.1f} s of episode -> {size_mb / sim_minutes:.1f} MB per minute "
              f"of episode (recorded in {minutes * 60:.1f} s wall)")
        out = subprocess.run([shutil.which("ros2"), "run", "uesf_bringup", "replay_check",
                              str(bag)], capture_output=True, text=True)
        m = re.search(r"= ([\d.]+)x real time", out.stdout)
        print(f"replay_check {bag.name}: {'OK' if out.returncode == 0 else 'MISMATCH'}; "
              f"throughput {m.group(1) if m else '?'}x real time")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--skip-recorder", action="store_true")
    ap.add_argument("--qos", choices=("reliable", "best_effort", "both"), default="both",
                    help="the benchmark camera's QoS (a sensor driver is best effort)")
    ap.add_argument("--shm", action="store_true",
                    help="run only: best effort with the bridge's 16 MiB shared-memory profile")
    ap.add_argument("--bags", nargs="*", type=Path, default=None)
    a = ap.parse_args()
    if not a.skip_recorder:
        # Fast DDS reads its profile once per process: --shm runs only that case.
        runs = ([("best_effort", True)] if a.shm else
                [(q, False) for q in (("reliable", "best_effort") if a.qos == "both"
                                      else (a.qos,))])
        for q, shm in runs:
            bench_recorder(a.seconds, q == "reliable", shm=shm)
    bags = a.bags if a.bags is not None else sorted(
        p for p in (REPO / "bags").glob("*") if (p / "metadata.yaml").exists())
    bench_episode_bags(bags)
    return 0


if __name__ == "__main__":
    sys.exit(main())
