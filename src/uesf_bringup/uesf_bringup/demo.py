"""``make demo`` = ``ros2 run uesf_bringup demo``: one simulated test episode.

    ros2 run uesf_bringup demo [--episode test-single-0000] [--out outputs/demo] [--checkpoint DIR]

runs the episode through bringup (bridge, policy node with the shipped default
checkpoint, recorder: ``run_episode_demo`` over ``uesf_bringup.sim``), prints the outcome and
the metrics, and leaves in outputs/demo/ the bag, episode.mp4 (camera beside a
top-down map) and router_weights.png (p_seek, p_follow over time with the true
stage marked, the paper's Fig. 3), drawn by ``episode_trace`` from the bag.  See docs/bags.md.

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
import importlib.resources
import json
import os
import shutil
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from uesf_sim_bridge.ros.procs import ChildProcess

from .episode_trace import plot_router_weights, trace_from_bag, write_video
from .sim import SimConfig, SimError, format_aggregate, run

DEFAULT_SECONDS = 8.0
DEFAULT_RATE_HZ = 30.0
DEFAULT_SIZE = "320x240"
POLICY_READY_TIMEOUT_S = 120.0    # the policy imports torch + transformers and loads the checkpoint
PRINT_PERIOD_S = 0.5              # one status line twice a second
TIMEOUT_SHOW_S = 1.5              # after the clip: long enough to see the image-timeout stop

# `make demo` = one test episode through bringup, then the bag turned into a
# video (camera | top-down map) and the router-weight plot (paper Fig. 3).
DEMO_EPISODE = "test-single-0000"
DEMO_OUT = Path("outputs") / "demo"
# Everything run_episode_demo writes into --out; a folder holding only these is a previous demo's.
DEMO_OUTPUTS = ("bags", "logs", "episode.mp4", "router_weights.png")


# --------------------------------------------------------------------- the clip demo (--clip)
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


def run_clip_demo(opts: argparse.Namespace) -> int:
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


# --------------------------------------------------------------------- the episode demo (make demo)
def describe_checkpoint(checkpoint: str) -> str:
    """One line naming the checkpoint the policy node will load, read from its config.json
    (no torch import), with a loud note when it is untrained."""
    directory = Path(checkpoint) if checkpoint else Path(
        str(importlib.resources.files("uesf_policy_node") / "default_checkpoint")).resolve()
    try:
        cfg = json.loads((directory / "config.json").read_text())
    except (OSError, ValueError) as exc:
        return f"{directory} (config.json unreadable: {exc}; the policy node will say more)"
    text = f"{directory} (preset {cfg.get('preset')}, head {cfg.get('head')})"
    if not cfg.get("trained", False):
        text += " - UNTRAINED: random weights, so the robot wanders; this shows the plumbing, not the policy"
    return text


def _clear_demo_out(out_dir: Path) -> None:
    """Make out_dir an empty demo folder; SimError if it holds anything demo did not write.

    Only DEMO_OUTPUTS (what a previous demo left) are removed: a folder with
    anything else in it (--out . or a home directory) is refused untouched.
    """
    if out_dir.exists() and not out_dir.is_dir():
        raise SimError(f"--out {out_dir} is a file: give a folder for the demo's outputs")
    if out_dir.is_dir():
        foreign = sorted(p.name for p in out_dir.iterdir() if p.name not in DEMO_OUTPUTS)
        if foreign:
            raise SimError(f"--out {out_dir} is not empty and was not made by demo (it holds "
                           f"{', '.join(foreign[:3])}{', ...' if len(foreign) > 3 else ''}): "
                           "give a new or empty folder")
        for name in DEMO_OUTPUTS:
            p = out_dir / name
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            elif p.exists() or p.is_symlink():
                p.unlink()
    out_dir.mkdir(parents=True, exist_ok=True)


def run_episode_demo(argv: list[str] | None = None) -> int:
    """`make demo`: one test episode through bringup -> bag, video, router plot, metrics."""
    ap = argparse.ArgumentParser(prog="demo", description=run_episode_demo.__doc__)
    ap.add_argument("--episode", default=DEMO_EPISODE)
    ap.add_argument("--out", type=Path, default=DEMO_OUT)
    ap.add_argument("--checkpoint", default="")
    ap.add_argument("--seek-budget", type=int, default=None)
    ap.add_argument("--follow-steps", type=int, default=None)
    a = ap.parse_args(argv)
    out_dir = Path(a.out)
    try:
        _clear_demo_out(out_dir)
    except SimError as exc:
        print(f"demo: error: {exc}", file=sys.stderr)
        return 2
    opts = SimConfig(episodes=[a.episode], record=out_dir / "bags", checkpoint=a.checkpoint,
                     seek_budget=a.seek_budget, follow_steps=a.follow_steps,
                     log_dir=out_dir / "logs")
    print(f"[demo] running {a.episode} through bridge + policy node + recorder "
          f"(logs in {out_dir / 'logs'})", flush=True)
    print(f"[demo] checkpoint: {describe_checkpoint(a.checkpoint)}", flush=True)
    try:
        events = run(opts)
    except SimError as exc:
        print(f"demo: error: {exc}", file=sys.stderr)
        return 1
    print(format_aggregate([e["metrics"] for e in events]))
    bag = out_dir / "bags" / a.episode
    tr = trace_from_bag(bag)
    video = write_video(tr, out_dir / "episode.mp4")
    png = plot_router_weights(tr, out_dir / "router_weights.png")
    print(f"[demo] bag {bag}\n[demo] video {video} ({len(tr.frames)} frames)\n"
          f"[demo] router weights plot {png}")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    try:
        if "--clip" in args:
            args.remove("--clip")
            return run_clip_demo(build_parser().parse_args(args))
        return run_episode_demo(args)
    except KeyboardInterrupt:
        print("demo: interrupted", flush=True)
        return 130


if __name__ == "__main__":
    sys.exit(main())
