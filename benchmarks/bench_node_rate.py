"""The policy node's achieved control rate while a 30 Hz 640x480 rgb8 camera streams over DDS.

    source ros2_ws/install/setup.bash
    python benchmarks/bench_node_rate.py [--seconds 20] [--rate 30] [--size 640x480] [--control-rate 10]
        [--compressed] [--checkpoint DIR] [--verbose]

Starts ``ros2 run uesf_policy_node policy`` (shipped default checkpoint unless
--checkpoint) and ``ros2 run uesf_bringup camera_clip`` as processes, listens to
/cmd_vel and /diagnostics, and prints:
- the achieved control rate from /cmd_vel arrival times while the camera streams
  (and the p50 / p95 / max interval between commands),
- skipped ticks over the streaming window (from diagnostics),
- the node's inference_ms_p50 (from diagnostics).
Goal: the spec's 10 Hz control rate held (../shared/spec/task-and-metrics.md).  Figures are printed, never asserted.
"""
from __future__ import annotations

import argparse
import os
import signal
import statistics
import sys
import time

# Our own DDS domain, localhost only, so that other runs on the machine never cross.
os.environ.setdefault("ROS_DOMAIN_ID", str(10 + os.getpid() % 90))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

WARMUP_S = 3.0                  # ignore the first seconds of the stream (window fills, caches warm)
READY_TIMEOUT_S = 120.0


def percentile(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(round(q / 100.0 * (len(s) - 1))))]


def main(argv: list[str] | None = None) -> int:
    import rclpy

    from uesf_bringup.demo import Monitor, ros2_exe
    from uesf_sim_bridge.ros.procs import ChildProcess

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=20.0, help="camera stream length [s]")
    p.add_argument("--rate", type=float, default=30.0, help="camera rate [Hz]")
    p.add_argument("--size", default="640x480", help="camera WIDTHxHEIGHT")
    p.add_argument("--control-rate", type=float, default=10.0, help="the node's control_rate_hz")
    p.add_argument("--checkpoint", default="", help="checkpoint dir (default: shipped)")
    p.add_argument("--compressed", action="store_true",
                   help="JPEG CompressedImage camera and compressed:=true on the node (decode cost included)")
    p.add_argument("--verbose", action="store_true", help="echo the children's logs")
    opts = p.parse_args(argv)

    ros2 = ros2_exe()
    policy_args = [ros2, "run", "uesf_policy_node", "policy", "--ros-args",
                   "-p", f"control_rate_hz:={float(opts.control_rate)}"]
    if opts.checkpoint:
        policy_args += ["-p", f"checkpoint:={opts.checkpoint}"]
    if opts.compressed:
        policy_args += ["-p", "compressed:=true"]
    rclpy.init()
    monitor = Monitor("uesf_bench_node_rate")
    policy = clip = None
    try:
        policy = ChildProcess(policy_args, name="policy", echo=opts.verbose)
        if not monitor.wait_for_phase(READY_TIMEOUT_S, alive=policy.running):
            print("\n".join(policy.lines))
            print("bench: the policy node did not start")
            return 1
        clip = ChildProcess([ros2, "run", "uesf_bringup", "camera_clip", "--seconds", str(opts.seconds),
                             "--rate", str(opts.rate), "--size", opts.size]
                            + (["--compressed"] if opts.compressed else []), name="clip", echo=opts.verbose)
        # The stream starts when the clip logs "publishing"; measure from WARMUP_S after that.
        while clip.running() and not any("publishing" in line for line in clip.lines):
            time.sleep(0.02)
        t_stream = time.monotonic()
        time.sleep(WARMUP_S)
        with monitor.lock:
            diag0 = dict(monitor.s.diag)
        t0 = time.monotonic()
        while clip.running():
            time.sleep(0.1)
        t1 = time.monotonic() - 0.1                          # last frames are still inside the timeout
        time.sleep(1.2)                                      # one more diagnostics message
        with monitor.lock:
            times = [t for t in monitor.s.cmd_times if t0 <= t <= t1]
            diag1 = dict(monitor.s.diag)
        clip_line = next((line for line in clip.lines if "clip done" in line), "")
    finally:
        for child in (clip, policy):
            if child is not None:
                child.stop(signal.SIGINT)
        monitor.close()
        rclpy.try_shutdown()

    if len(times) < 2:
        print("bench: no /cmd_vel received while streaming")
        return 1
    gaps = [(b - a) * 1e3 for a, b in zip(times, times[1:])]
    rate = (len(times) - 1) / (times[-1] - times[0])
    skipped = int(diag1.get("skipped_ticks", 0)) - int(diag0.get("skipped_ticks", 0))
    print(f"policy node control rate (target {opts.control_rate:g} Hz), camera {opts.size} "
          f"{'JPEG' if opts.compressed else 'rgb8'} at "
          f"{opts.rate:g} Hz for {opts.seconds:g} s, measured over {t1 - t0:.1f} s after {WARMUP_S:g} s warm-up")
    print(f"  camera: {clip_line.split(']: ')[-1] if clip_line else '?'}")
    print(f"  /cmd_vel: {len(times)} messages, achieved {rate:.2f} Hz; interval p50 {statistics.median(gaps):.1f} ms, "
          f"p95 {percentile(gaps, 95):.1f} ms, max {max(gaps):.1f} ms")
    print(f"  skipped ticks while streaming: {skipped} (total {diag1.get('skipped_ticks')})")
    print(f"  inference_ms_p50 (diagnostics): {diag1.get('inference_ms_p50')} ms; step_ms_p50 "
          f"{diag1.get('step_ms_p50')} ms; node-side rate {diag1.get('control_rate_hz')} Hz; "
          f"frames_in_window {diag1.get('frames_in_window')}; images_dropped {diag1.get('images_dropped')}")
    held = rate >= 0.98 * opts.control_rate and skipped == 0
    print(f"  goal {opts.control_rate:g} Hz held: {'yes' if held else 'NO'} (stream started "
          f"{t0 - t_stream:.1f} s before the window)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
