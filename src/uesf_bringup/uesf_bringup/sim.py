"""`ros2 run uesf_bringup sim [--episodes ...] [--record DIR] [--checkpoint DIR]`: the simulated loop.

Starts, as separate processes exactly as a user would with `ros2 run`:
  1. the recorder (with --record; first, so it sees everything),
  2. the policy node (use_sim_time),
  3. the bridge (lockstep by default), which runs the episodes and exits,
each with its parameters from config/*.yaml (--ros-args --params-file) and the
command-line overrides after it.  It prints each episode's outcome and metrics
as the bridge's end events arrive on /uesf/episode, then the aggregate, and
shuts down in order: the bridge exits by itself, the policy node gets SIGINT
(its last command is zero), the recorder gets SIGINT last (so the zero
command is in the bag, and the bags are closed).  Every child runs in its own
process group and is killed with it if it does not exit in
procs.STOP_TIMEOUT_S: no orphans.  The children and the event collection are
uesf_sim_bridge.ros.ros_runner.EpisodeRun, as for `bench --ros`.

--camera-dropout START:DURATION (sim seconds, repeatable) puts a relay between
the bridge's camera and the policy that drops the frames in that window (the
bridge's /clock is relayed too, after each frame, keeping the lockstep order),
so a bag shows how the node handles a dead camera.

With --record DIR, each episode becomes one bag DIR/<episode_id> (metadata
custom_data: episode id, checkpoint path and sha256, recorder drops).
``demo`` (``make demo``) runs one episode through ``run`` and draws its bag with
``episode_trace``.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path

from uesf_sim_bridge.ros.procs import ChildProcess
from uesf_sim_bridge.ros.ros_runner import BRIDGE, EpisodeRun, RosRunError

# Wall seconds for the nodes to come up (torch + checkpoint, MuJoCo, DDS discovery).
STARTUP_TIMEOUT_S = 120.0
# Wall seconds for the recorder to open its bag (it imports no torch).
RECORDER_READY_TIMEOUT_S = 60.0
# Wall seconds allowed per control step on a busy 2-core CPU (policy step,
# render, DDS round trips), with a wide margin; sets the run's time limit.
STEP_BUDGET_S = 0.5
# Topics the dropout relay moves the bridge's outputs to.
RELAY_CAMERA_TOPIC = "/uesf/sim/camera_raw"
RELAY_CLOCK_TOPIC = "/uesf/sim/clock"
# What the bridge publishes that a bag must hold from the episode's first
# message on (the recorder subscribes to each once its publisher appears).
# What the recorder logs the moment its bag writer fails (bags.BagSink.on_error).
RECORDER_FAILED = "[record] error: bag writer failed"
BRIDGE_TOPICS = ("/camera/image_raw", "/clock", "/uesf/instruction", "/uesf/episode",
                 "/odom", "/uesf/ground_truth/robot", "/uesf/ground_truth/people")


# safety: the policy's /cmd_vel is remapped here and the collision monitor reads it.
SAFETY_CMD_IN_TOPIC = "/cmd_vel_in"


class SimError(RuntimeError):
    """The run could not complete; the message says why (and quotes the logs)."""


@dataclass
class SimConfig:
    episodes: list[str] = field(default_factory=list)   # episode ids; empty = generated
    split: str | None = None
    setting: str | None = None
    index: int | None = None
    num: int | None = None
    record: Path | None = None
    checkpoint: str = ""
    mode: str | None = None
    seek_budget: int | None = None
    follow_steps: int | None = None
    dropouts: list[tuple[float, float]] = field(default_factory=list)   # (start, duration) sim s
    config_dir: Path | None = None
    log_dir: Path | None = None
    timeout_s: float | None = None
    quiet: bool = False
    safety: bool = False          # the collision monitor between the policy and the base

    def __post_init__(self):
        if self.mode not in (None, "lockstep", "realtime"):
            raise ValueError(f"--mode {self.mode}: use lockstep or realtime")
        for name in ("num", "seek_budget", "follow_steps"):
            v = getattr(self, name)
            if v is not None and v < 1:
                raise ValueError(f"--{name.replace('_', '-')} {v}: give at least 1")
        for start, dur in self.dropouts:
            if start < 0 or dur <= 0:
                raise ValueError(f"--camera-dropout {start}:{dur}: START >= 0 and DURATION > 0 "
                                 "(sim seconds)")
        if self.record is not None and Path(self.record).exists() and any(
                Path(self.record).iterdir()):
            raise ValueError(f"--record {self.record} exists and is not empty: choose a new folder")


# Deprecated alias of SimConfig, kept for one release (configuration classes are *Config).
SimOptions = SimConfig


def config_dir() -> Path:
    """The installed share/uesf_bringup/config, else the source tree's config/."""
    try:
        from ament_index_python.packages import get_package_share_directory
        share = Path(get_package_share_directory("uesf_bringup")) / "config"
        if (share / "bridge.yaml").exists():
            return share
    except Exception:  # not installed (ament index missing): fall back to the source
        pass
    return Path(__file__).resolve().parents[1] / "config"


def _param(name: str, value) -> list[str]:
    if isinstance(value, bool):
        value = "true" if value else "false"
    elif isinstance(value, (list, tuple)):
        value = "[" + ",".join(json.dumps(v) for v in value) + "]"
    return ["-p", f"{name}:={value}"]


def _ros_args(params_file: Path, overrides: dict, remaps: dict | None = None) -> list[str]:
    args = ["--ros-args", "--params-file", str(params_file)]
    for k, v in overrides.items():
        args += _param(k, v)
    for src, dst in (remaps or {}).items():
        args += ["-r", f"{src}:={dst}"]
    return args


def bridge_command(ros2: str, opts: SimConfig, cfg: Path) -> list[str]:
    over: dict = {}
    if opts.episodes:
        over["episode_ids"] = ",".join(opts.episodes)
    for key, val in (("split", opts.split), ("setting", opts.setting),
                     ("episode_index", opts.index), ("num_episodes", opts.num),
                     ("mode", opts.mode), ("seek_budget", opts.seek_budget),
                     ("follow_steps", opts.follow_steps)):
        if val is not None:
            over[key] = val
    remaps = ({"/camera/image_raw": RELAY_CAMERA_TOPIC, "/clock": RELAY_CLOCK_TOPIC}
              if opts.dropouts else None)
    return [ros2, "run", "uesf_sim_bridge", "bridge",
            *_ros_args(cfg / "bridge.yaml", over, remaps)]


def policy_command(ros2: str, opts: SimConfig, cfg: Path) -> list[str]:
    over = {"checkpoint": opts.checkpoint} if opts.checkpoint else {}
    # safety: the policy feeds the monitor, which alone publishes /cmd_vel (ros-interfaces.md)
    remaps = {"/cmd_vel": SAFETY_CMD_IN_TOPIC} if opts.safety else None
    return [ros2, "run", "uesf_policy_node", "policy",
            *_ros_args(cfg / "policy.yaml", over, remaps)]


def monitor_command(ros2: str, opts: SimConfig, cfg: Path) -> list[str]:
    return [ros2, "run", "uesf_policy_node", "collision_monitor",
            *_ros_args(cfg / "collision_monitor.yaml", {"use_sim_time": True,
                                                        "cmd_vel_in_topic": SAFETY_CMD_IN_TOPIC})]


def record_command(ros2: str, opts: SimConfig, cfg: Path, meta: dict) -> list[str]:
    args = [ros2, "run", "uesf_bringup", "record", "--out", str(opts.record),
            "--split-on-episode"]
    for k, v in meta.items():
        args += ["--meta", f"{k}={v}"]
    return args + _ros_args(cfg / "record.yaml", {})


def format_result(event: dict) -> str:
    m = event.get("metrics", {})
    keys = ("success", "found", "found_step", "seek_steps", "follow_successes",
            "follow_steps_planned", "spl", "path_length", "seek_collision_steps",
            "follow_collision")
    shown = ", ".join(f"{k}={_fmt(m[k])}" for k in keys if k in m)
    return (f"episode {event.get('episode_id')} ({event.get('number', 0) + 1}/"
            f"{event.get('total', '?')}): {event.get('outcome', m.get('outcome'))}: {shown}")


def _fmt(v):
    return f"{v:.3f}" if isinstance(v, float) else str(v)


def format_aggregate(results: list[dict]) -> str:
    from uesf_sim_bridge.task.metrics import aggregate
    a = aggregate(results)
    lo, hi = a["tsr_ci95"]
    return (f"{a['episodes']} episode(s): TSR {a['tsr']:.2f} (95% CI {lo:.2f}-{hi:.2f}), "
            f"CR {a['cr']:.2f}, FR {a['fr']:.2f}, SPL {a['spl']:.2f}, seek collisions "
            f"{a['seek_collisions']:.2f}, outcomes {a['outcomes']}")


class _Relay:
    """Relays the bridge's camera and clock, dropping frames in the dropout windows."""

    def __init__(self, node, dropouts: list[tuple[float, float]]):
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import Image
        self.windows = [(s, s + d) for s, d in dropouts]
        self.dropped = 0
        self._t0 = None
        clock_qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        # Reliable like the bridge's camera (a best-effort subscriber matches it too).
        cam_qos = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)
        self.cam_pub = node.create_publisher(Image, "/camera/image_raw", cam_qos)
        self.clock_pub = node.create_publisher(Clock, "/clock", clock_qos)
        # Created in this order: a frame and the clock after it, when both are
        # ready in one executor pass, are relayed frame first (as the bridge sent them).
        node.create_subscription(Image, RELAY_CAMERA_TOPIC, self._on_image, cam_qos)
        node.create_subscription(Clock, RELAY_CLOCK_TOPIC, self.clock_pub.publish, clock_qos)

    def _on_image(self, msg) -> None:
        t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        if any(a <= t < b for a, b in self.windows):
            self.dropped += 1
            return
        self.cam_pub.publish(msg)


def run(opts: SimConfig, out=print) -> list[dict]:
    """Run the episodes; per-episode end events in order.  SimError on failure."""
    ros2 = shutil.which("ros2")
    if ros2 is None:
        raise SimError("`ros2` is not on PATH: source ros2_ws/install/setup.bash first")
    cfg = Path(opts.config_dir) if opts.config_dir else config_dir()
    for name in ("bridge.yaml", "policy.yaml", "record.yaml") + \
            (("collision_monitor.yaml",) if opts.safety else ()):
        if not (cfg / name).exists():
            raise SimError(f"config {cfg / name} is missing: reinstall with scripts/setup.sh "
                           "or give --config-dir")
    work = Path(opts.log_dir) if opts.log_dir else Path(
        os.environ.get("UESF_LOG_DIR", "outputs/sim_logs"))
    work.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

    def on_start(ev: dict) -> None:
        if not opts.quiet:
            out(f"[sim] episode {ev.get('episode_id')} started: {ev.get('instruction')!r}")

    n_expected = len(opts.episodes) or opts.num or None
    failure = None
    with EpisodeRun(work, env, node_name="uesf_sim", expected=n_expected, on_start=on_start,
                    on_end=lambda ev: out(format_result(ev))) as runner:
        relay = _Relay(runner.node, opts.dropouts) if opts.dropouts else None
        try:
            _start_nodes(runner, ros2, opts, cfg)
            budget = (opts.seek_budget or 500) + (opts.follow_steps or 200)
            timeout = opts.timeout_s or STARTUP_TIMEOUT_S + (n_expected or 1) * budget * STEP_BUDGET_S
            recorder = runner.children.get("record")
            failure = runner.collect(timeout, check=(lambda: _recorder_failure(recorder))
                                     if recorder is not None else None)
        except RosRunError as exc:
            failure = str(exc)
        except KeyboardInterrupt:
            failure = "interrupted"
    codes, children = runner.codes, runner.children
    if relay is not None and not opts.quiet:
        out(f"[sim] camera dropout: {relay.dropped} frames dropped")
    if opts.record is not None and "record" in children:
        bag_problems = _name_bags(Path(opts.record), out)
        if bag_problems and not failure:
            failure = "; ".join(bag_problems)
    if failure:
        raise SimError(f"sim failed: {failure}\n{runner.log_tails()}")
    if codes.get("record") not in (0, None):
        raise SimError(f"the recorder exited with code {codes['record']}:\n"
                       f"{children['record'].tail()}")
    return list(runner.ends.values())


def _start_nodes(runner: EpisodeRun, ros2: str, opts: SimConfig, cfg: Path) -> None:
    """Recorder, bridge, monitor, policy, each once the one before it is ready."""
    if opts.record is not None:
        # Recorder, then bridge; the policy only once the recorder subscribed to
        # the bridge's topics: a lockstep bridge starts the episode (instruction,
        # first frame) as soon as a policy is up, and a bag that misses the
        # episode's first frames cannot be replay-checked.
        runner.launch("record", record_command(ros2, opts, cfg, _record_meta(opts)))
        runner.wait_ready("record", "recording", RECORDER_READY_TIMEOUT_S)
        runner.launch(BRIDGE, bridge_command(ros2, opts, cfg))
        for topic in BRIDGE_TOPICS:
            runner.wait_ready("record", f"subscribed {topic} ", STARTUP_TIMEOUT_S, also=BRIDGE)
    if opts.safety:
        runner.launch("monitor", monitor_command(ros2, opts, cfg))
        runner.wait_ready("monitor", "zones:", STARTUP_TIMEOUT_S)
    runner.launch("policy", policy_command(ros2, opts, cfg))
    if BRIDGE not in runner.children:
        runner.launch(BRIDGE, bridge_command(ros2, opts, cfg))
    runner.wait_ready("policy", "uesf_policy ready", STARTUP_TIMEOUT_S)


def _recorder_failure(child: ChildProcess) -> str | None:
    """The recorder's write-failure line, once it logged one: the episode is not fully recorded."""
    for line in child.output().splitlines():
        if RECORDER_FAILED in line:
            return f"the recorder failed, episodes from here on are not recorded: {line.strip()}"
    return None


def _record_meta(opts: SimConfig) -> dict:
    from uesf_policy_node.model.checkpoint import DEFAULT_CHECKPOINT_DIR

    from .bags import checkpoint_hash
    ckpt = Path(opts.checkpoint) if opts.checkpoint else Path(DEFAULT_CHECKPOINT_DIR)
    meta = {"checkpoint": "default" if not opts.checkpoint else str(ckpt),
            "checkpoint_sha256": checkpoint_hash(ckpt) if ckpt.is_dir() else "",
            "recorded_by": "ros2 run uesf_bringup sim"}
    if opts.dropouts:
        meta["camera_dropout"] = ",".join(f"{s:g}:{d:g}" for s, d in opts.dropouts)
    return meta


def _name_bags(folder: Path, out) -> list[str]:
    """episode_000 ... -> <episode_id> (the bag's custom_data says which).

    The id comes from whoever published /uesf/episode: only an id of the
    episode grammar (episodes.EPISODE_ID_RE, a plain file name) renames a bag;
    any other keeps its episode_NNN name.  Returns the problems found (bags
    that do not open, or that the recorder closed after a write failure).
    """
    from uesf_sim_bridge.task.episodes import is_episode_id

    from .bags import BagError, BagReader
    problems = []
    if not folder.is_dir():
        return problems
    for bag in sorted(folder.glob("episode_*")):
        try:
            with BagReader(bag) as r:
                eid = r.custom_data.get("episode_id")
                error = r.custom_data.get("recorder_error", "")
                size = sum(f.stat().st_size for f in bag.iterdir()) / 2**20
                n = r.message_count
        except BagError as exc:
            out(f"[sim] {bag}: {exc}")
            problems.append(f"{bag}: {exc}")
            continue
        if eid and not is_episode_id(eid):
            out(f"[sim] {bag}: episode id {eid!r} is not SPLIT-SETTING-INDEX: name kept")
            eid = None
        target = folder / eid if eid else bag
        if eid and not target.exists():
            bag.rename(target)
        if error:
            problems.append(f"bag {target} is incomplete: the recorder failed ({error})")
        out(f"[sim] bag {target} ({n} messages, {size:.1f} MB)"
            + (f" INCOMPLETE: recorder failed ({error})" if error else ""))
    return problems


def _dropout(text: str) -> tuple[float, float]:
    start, sep, dur = text.partition(":")
    try:
        return float(start), float(dur)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: write START:DURATION in sim seconds, "
                                         "e.g. 3:1.5") from None


def parse_args(argv: list[str] | None) -> SimConfig:
    ap = argparse.ArgumentParser(prog="sim", description="Run episodes through the real bridge "
                                 "and policy nodes; print outcomes and metrics.")
    ap.add_argument("--episodes", nargs="+", default=[],
                    help="episode ids, e.g. test-single-0000 (comma or space separated)")
    ap.add_argument("--split", choices=("train", "val", "test"), default=None)
    ap.add_argument("--setting", choices=("single", "multi"), default=None)
    ap.add_argument("--index", type=int, default=None, help="first generated episode index")
    ap.add_argument("--num", type=int, default=None, help="number of generated episodes")
    ap.add_argument("--record", type=Path, default=None, help="record a bag per episode here")
    ap.add_argument("--checkpoint", default="", help="policy checkpoint (default: shipped)")
    ap.add_argument("--mode", choices=("lockstep", "realtime"), default=None)
    ap.add_argument("--seek-budget", type=int, default=None,
                    help="seek budget in steps (spec 500; lower for short runs)")
    ap.add_argument("--follow-steps", type=int, default=None, help="following steps (spec 200)")
    ap.add_argument("--camera-dropout", type=_dropout, action="append", default=[],
                    metavar="START:DURATION", help="drop camera frames in this sim-time window")
    ap.add_argument("--config-dir", type=Path, default=None, help="folder with bridge.yaml, "
                    "policy.yaml, record.yaml (default: the installed config)")
    ap.add_argument("--log-dir", type=Path, default=None,
                    help="node logs (default outputs/sim_logs)")
    ap.add_argument("--timeout", type=float, default=None, help="wall-clock limit [s]")
    ap.add_argument("--safety", action="store_true",
                    help="start the collision monitor (config/collision_monitor.yaml) between "
                         "the policy and the base")
    a = ap.parse_args(argv)
    episodes = [e for item in a.episodes for e in item.split(",") if e]
    try:
        return SimConfig(episodes=episodes, split=a.split, setting=a.setting, index=a.index,
                         num=a.num, record=a.record, checkpoint=a.checkpoint, mode=a.mode,
                         seek_budget=a.seek_budget, follow_steps=a.follow_steps,
                         dropouts=a.camera_dropout, config_dir=a.config_dir,
                         log_dir=a.log_dir, timeout_s=a.timeout, safety=a.safety)
    except ValueError as exc:
        ap.error(str(exc))


def main(argv: list[str] | None = None) -> int:
    opts = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        events = run(opts)
    except SimError as exc:
        print(f"sim: error: {exc}", file=sys.stderr)
        return 1
    print(format_aggregate([e["metrics"] for e in events]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
