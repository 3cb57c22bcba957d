"""``make demo`` = ``ros2 run uesf_bringup demo``: one simulated test episode.

    ros2 run uesf_bringup demo [--episode test-single-0000] [--out outputs/demo] [--checkpoint DIR]

runs the episode through bringup (bridge, policy node with the shipped default
checkpoint, recorder: ``uesf_bringup.sim.run_demo``), prints the outcome and
the metrics, and leaves in outputs/demo/ the bag, episode.mp4 (camera beside a
top-down map) and router_weights.png (p_seek, p_follow over time with the true
stage marked, the paper's Fig. 3).  See docs/bags.md.

The first demo, the policy node on a synthetic camera clip, is still there:

    ros2 run uesf_bringup demo --clip [--seconds 8] [--rate 30] [--size 320x240] [--checkpoint DIR]

and works as follows:

1. starts ``ros2 run uesf_policy_node policy`` as a process (its log is shown
   with a ``policy |`` prefix) and waits until it publishes /uesf/phase;
2. runs ``ros2 run uesf_bringup camera_clip`` (a synthetic corridor with a
   person walking in, plus the instruction);
3. listens to /cmd_vel, /uesf/phase, /uesf/router_weights and /diagnostics and
   prints the phase and commands twice a second;
4. after the clip, shows the camera-timeout stop, sends SIGINT to the policy and
   checks that the last command it published is zero; prints a summary.

Exit code 0 when the policy ran, commanded motion and stopped with a zero
command.  The children are uesf_sim_bridge.ros.procs.ChildProcess; `Monitor` is
reused by benchmarks/bench_node_rate.py.
"""
from __future__ import annotations

import argparse
import os
import shutil
import signal
import sys
import threading
import time
from dataclasses import dataclass, field

from uesf_sim_bridge.ros.procs import ChildProcess

DEFAULT_SECONDS = 8.0
DEFAULT_RATE_HZ = 30.0
DEFAULT_SIZE = "320x240"
POLICY_READY_TIMEOUT_S = 120.0    # the policy imports torch + transformers and loads the checkpoint
PRINT_PERIOD_S = 0.5              # one status line twice a second
TIMEOUT_SHOW_S = 1.5              # after the clip: long enough to see the image-timeout stop


@dataclass
class Snapshot:
    """What the monitor has heard so far (all times: time.monotonic())."""

    cmd_times: list[float] = field(default_factory=list)
    cmds: list[tuple[float, float]] = field(default_factory=list)     # (v, omega)
    phase: str | None = None
    phase_counts: dict[str, int] = field(default_factory=dict)
    router: tuple[float, float] | None = None
    diag: dict[str, str] = field(default_factory=dict)


class Monitor:
    """An rclpy node (spun in a thread) that records the policy node's outputs."""

    def __init__(self, node_name: str = "uesf_demo_monitor"):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import Twist
        from rclpy.executors import SingleThreadedExecutor
        from std_msgs.msg import Float32MultiArray, String

        self.node = rclpy.create_node(node_name)
        self.lock = threading.Lock()
        self.s = Snapshot()
        self.node.create_subscription(Twist, "/cmd_vel", self._on_cmd, 50)
        self.node.create_subscription(String, "/uesf/phase", self._on_phase, 50)
        self.node.create_subscription(Float32MultiArray, "/uesf/router_weights", self._on_router, 50)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 10)
        self._executor = SingleThreadedExecutor()
        self._executor.add_node(self.node)
        self._thread = threading.Thread(target=self._executor.spin, daemon=True)
        self._thread.start()

    def _on_cmd(self, msg) -> None:
        with self.lock:
            self.s.cmd_times.append(time.monotonic())
            self.s.cmds.append((msg.linear.x, msg.angular.z))

    def _on_phase(self, msg) -> None:
        with self.lock:
            self.s.phase = msg.data
            self.s.phase_counts[msg.data] = self.s.phase_counts.get(msg.data, 0) + 1

    def _on_router(self, msg) -> None:
        if len(msg.data) == 2:
            with self.lock:
                self.s.router = (float(msg.data[0]), float(msg.data[1]))

    def _on_diag(self, msg) -> None:
        for st in msg.status:
            if st.name == "uesf_policy":
                with self.lock:
                    self.s.diag = {kv.key: kv.value for kv in st.values}

    def wait_for_phase(self, timeout: float, alive=lambda: True) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and alive():
            with self.lock:
                if self.s.phase is not None:
                    return True
            time.sleep(0.1)
        return False

    def close(self) -> None:
        self._executor.shutdown()
        self._thread.join(5)
        self.node.destroy_node()


def ros2_exe() -> str:
    exe = shutil.which("ros2")
    if exe is None:
        raise SystemExit("demo: `ros2` is not on PATH; run `source ros2_ws/install/setup.bash` first "
                         "(or use `make demo`)")
    return exe


def status_line(t: float, s: Snapshot) -> str:
    v, w = s.cmds[-1] if s.cmds else (float("nan"), float("nan"))
    router = f"p_seek={s.router[0]:.2f} p_follow={s.router[1]:.2f}" if s.router else "router=-"
    return (f"t={t:5.1f} s  phase={str(s.phase):7s} v={v:+.2f} m/s  omega={w:+.2f} rad/s  {router}  "
            f"window={s.diag.get('frames_in_window', '-')}  step={s.diag.get('inference_ms_p50', '-')} ms")


def run_demo(opts: argparse.Namespace) -> int:
    import rclpy

    ros2 = ros2_exe()
    policy_args = [ros2, "run", "uesf_policy_node", "policy"]
    if opts.checkpoint:
        policy_args += ["--ros-args", "-p", f"checkpoint:={opts.checkpoint}"]
    rclpy.init()
    monitor, policy, clip = None, None, None
    try:
        monitor = Monitor()
        print(f"demo: starting the policy node: {' '.join(policy_args[1:])}", flush=True)
        policy = ChildProcess(policy_args, name="policy", echo=True)
        if not monitor.wait_for_phase(POLICY_READY_TIMEOUT_S, alive=policy.running):
            print("demo: the policy node did not come up (see its log above)", flush=True)
            return 1
        clip_args = [ros2, "run", "uesf_bringup", "camera_clip", "--seconds", str(opts.seconds),
                     "--rate", str(opts.rate), "--size", opts.size]
        print(f"demo: playing the camera clip: {' '.join(clip_args[1:])}", flush=True)
        t0 = time.monotonic()
        clip = ChildProcess(clip_args, name="clip", echo=True)
        next_print, clip_done_at = t0, None
        while clip_done_at is None or time.monotonic() < clip_done_at + TIMEOUT_SHOW_S:
            if not policy.running():
                print("demo: the policy node exited early", flush=True)
                return 1
            if clip_done_at is None and not clip.running():
                clip_done_at = time.monotonic()
                print(f"demo: clip finished (exit code {clip.popen.returncode}); no more images, so the "
                      "policy must stop within image_timeout_s", flush=True)
            if time.monotonic() >= next_print:
                with monitor.lock:
                    print(status_line(time.monotonic() - t0, monitor.s), flush=True)
                next_print += PRINT_PERIOD_S
            time.sleep(0.05)
        print("demo: stopping the policy node (SIGINT)", flush=True)
        rc = policy.stop(signal.SIGINT)
        time.sleep(0.5)                                   # the final zero may still be in flight
        return summarize(monitor.s, rc, time.monotonic() - t0)
    finally:
        for child in (clip, policy):
            if child is not None:
                child.stop()
        if monitor is not None:
            monitor.close()
        rclpy.try_shutdown()


def summarize(s: Snapshot, policy_rc: int, elapsed: float) -> int:
    moving = sum(1 for v, w in s.cmds if v != 0.0 or w != 0.0)
    last = s.cmds[-1] if s.cmds else None
    last_zero = last == (0.0, 0.0)
    print("demo: summary", flush=True)
    print(f"  /cmd_vel messages: {len(s.cmds)} in {elapsed:.1f} s, {moving} non-zero", flush=True)
    print(f"  phases published: {dict(sorted(s.phase_counts.items()))}", flush=True)
    if s.diag:
        print(f"  diagnostics: inference_ms_p50={s.diag.get('inference_ms_p50')} "
              f"control_rate_hz={s.diag.get('control_rate_hz')} skipped_ticks={s.diag.get('skipped_ticks')} "
              f"trained={s.diag.get('trained')} checkpoint={s.diag.get('checkpoint')}", flush=True)
    print(f"  policy exit code: {policy_rc}; last /cmd_vel: {last} -> {'zero' if last_zero else 'NOT ZERO'}",
          flush=True)
    ok = policy_rc == 0 and moving > 0 and last_zero
    print(f"demo: {'OK' if ok else 'FAILED'}", flush=True)
    return 0 if ok else 1


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ros2 run uesf_bringup demo", description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=DEFAULT_SECONDS, help="clip length [s] (default 8)")
    p.add_argument("--rate", type=float, default=DEFAULT_RATE_HZ, help="camera rate [Hz] (default 30)")
    p.add_argument("--size", default=DEFAULT_SIZE, help="camera WIDTHxHEIGHT (default 320x240)")
    p.add_argument("--checkpoint", default="", help="checkpoint directory (default: the shipped one)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    try:
        if "--clip" in args:
            args.remove("--clip")
            return run_demo(build_parser().parse_args(args))
        from .sim import run_demo as run_episode_demo  # the full simulated episode
        return run_episode_demo(args)
    except KeyboardInterrupt:
        print("demo: interrupted", flush=True)
        return 130


if __name__ == "__main__":
    sys.exit(main())
