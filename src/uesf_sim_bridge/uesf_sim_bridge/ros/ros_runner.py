"""`bench --ros`: the same episodes through the real bridge and policy nodes over DDS.

``run_episodes_ros`` starts two processes, exactly as a user would:

- ``ros2 run uesf_sim_bridge bridge`` in lockstep mode with the episodes in a
  JSONL file, and
- ``ros2 run uesf_policy_node policy`` with ``use_sim_time`` and the checkpoint,

collects the ``end`` events on /uesf/episode over DDS and returns their
per-episode metrics, one dict per episode in the given order, in the shape the
in-process runner (bench.run_episode) returns: ``EpisodeEvaluator.result()``
plus ``instruction`` and ``wall_s`` (wall seconds from the start event to the
end event).

Lockstep makes the run deterministic: the bridge publishes frame k at sim time
t_k, then /clock t_k; the policy's control timer (on sim time) fires once per
clock step and answers with one command; the bridge applies it for one step and
publishes frame k+1.  See docs/bridge.md.

This is a ROS tool: it imports rclpy (only inside the functions that need it).
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

from ..task.metrics import FOLLOW_STEPS, SEEK_BUDGET

# Wall seconds allowed for both nodes to start (torch + checkpoint, MuJoCo).
STARTUP_BUDGET_S = 120.0
# Wall seconds allowed per simulated control step (policy step + render +
# DDS round trip on a busy 2-core CPU, with a wide margin).
STEP_BUDGET_S = 0.5
# Wall seconds to wait for a process to exit after SIGINT before SIGKILL.
STOP_TIMEOUT_S = 15.0
# Lines of a process log quoted in an error.
LOG_TAIL_LINES = 15


# safety: the policy's /cmd_vel is remapped here; the collision monitor reads it.
SAFETY_CMD_IN_TOPIC = "/cmd_vel_in"


class RosRunError(RuntimeError):
    """The ROS run did not complete; the message says why and quotes the logs."""


@dataclass
class RosRunConfig:
    """How `bench --ros` runs the nodes.

    checkpoint: policy checkpoint directory; None or "" = the shipped default.
    image_size: (H, W) the bridge renders (the in-process runner's size).
    domain_id: ROS_DOMAIN_ID for the nodes and the collector; None = inherit
    the environment's.  Discovery is always localhost-only.
    policy_threads: torch CPU threads of the policy process (OMP_NUM_THREADS);
    None = torch's default.  Match the in-process runner's to compare exactly.
    """

    checkpoint: str | None = None
    image_size: tuple[int, int] = (128, 128)
    device: str = "cpu"
    seek_budget: int = SEEK_BUDGET
    follow_steps: int = FOLLOW_STEPS
    stamped: bool = False
    domain_id: int | None = None
    policy_threads: int | None = None
    timeout_s: float | None = None           # None = STARTUP_BUDGET_S + steps * STEP_BUDGET_S
    log_dir: str | None = None               # None = a temporary directory
    extra_bridge_params: dict = field(default_factory=dict)
    extra_policy_params: dict = field(default_factory=dict)
    safety: bool = False                     # the collision monitor between policy and bridge

    def __post_init__(self):
        h, w = (int(v) for v in self.image_size)
        if h < 1 or w < 1:
            raise ValueError(f"image_size must be (H, W) with positive sides, got {self.image_size}")
        self.image_size = (h, w)
        if self.domain_id is not None and not 0 <= int(self.domain_id) <= 232:
            raise ValueError(f"domain_id must be in 0..232 (ROS 2 on Linux), got {self.domain_id}")
        if self.policy_threads is not None and int(self.policy_threads) < 1:
            raise ValueError(f"policy_threads must be >= 1, got {self.policy_threads}")
        for name in ("seek_budget", "follow_steps"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")


def _param(name: str, value) -> list[str]:
    if isinstance(value, bool):
        text = "true" if value else "false"
    else:
        text = str(value)
    return ["-p", f"{name}:={text}"]


def _tail(path: Path, lines: int = LOG_TAIL_LINES) -> str:
    try:
        text = path.read_text(errors="replace").rstrip().splitlines()
    except OSError:
        return "(no log)"
    return "\n".join("    " + line for line in text[-lines:])


class _Proc:
    def __init__(self, args: list[str], log: Path, env: dict):
        self.args, self.log = args, log
        self._fh = open(log, "wb")
        self.popen = subprocess.Popen(args, stdout=self._fh, stderr=subprocess.STDOUT, env=env,
                                      start_new_session=True)

    def poll(self):
        return self.popen.poll()

    def stop(self) -> int | None:
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGINT)
            try:
                self.popen.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(5)
        self._fh.close()
        return self.popen.returncode


def bridge_command(ros2: str, episode_file: Path, cfg: RosRunConfig) -> list[str]:
    h, w = cfg.image_size
    args = [ros2, "run", "uesf_sim_bridge", "bridge", "--ros-args"]
    params = {"mode": "lockstep", "episode_file": str(episode_file), "image_width": w,
              "image_height": h, "seek_budget": cfg.seek_budget,
              "follow_steps": cfg.follow_steps, "exit_on_done": True, "stamped": cfg.stamped,
              **cfg.extra_bridge_params}
    for k, v in params.items():
        args += _param(k, v)
    return args


def policy_command(ros2: str, cfg: RosRunConfig) -> list[str]:
    args = [ros2, "run", "uesf_policy_node", "policy", "--ros-args"]
    params = {"use_sim_time": True, "device": cfg.device, "stamped": cfg.stamped}
    if cfg.checkpoint:          # unset = the node's shipped default ('-p x:=' does not parse)
        params["checkpoint"] = str(cfg.checkpoint)
    params.update(cfg.extra_policy_params)
    for k, v in params.items():
        args += _param(k, v)
    if cfg.safety:              # the monitor alone publishes /cmd_vel (ros-interfaces.md)
        args += ["-r", f"/cmd_vel:={SAFETY_CMD_IN_TOPIC}"]
    return args


def monitor_command(ros2: str, cfg: RosRunConfig) -> list[str]:
    """The collision monitor with the shipped zones, on sim time, reading the policy."""
    from uesf_policy_node.collision_monitor import default_params_file
    args = [ros2, "run", "uesf_policy_node", "collision_monitor", "--ros-args",
            "--params-file", str(default_params_file())]
    for k, v in {"use_sim_time": True, "cmd_vel_in_topic": SAFETY_CMD_IN_TOPIC,
                 "enable_stamped_cmd_vel": cfg.stamped}.items():
        args += _param(k, v)
    return args


def run_episodes_ros(specs: Sequence, cfg: RosRunConfig | None = None,
                     progress: Callable[[dict], None] | None = None) -> list[dict]:
    """Run ``specs`` (EpisodeSpecs) through the real nodes; per-episode metrics in order.

    ``progress`` is called with each end event as it arrives.  Raises
    RosRunError (with the nodes' log tails) if a node fails or time runs out.
    """
    import rclpy   # rclpy and the message modules: loaded only when episodes run over DDS
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    from .conversions import parse_episode_event

    cfg = cfg or RosRunConfig()
    specs = list(specs)
    if not specs:
        raise ValueError("run_episodes_ros needs at least one episode")
    ids = [s.episode_id for s in specs]
    if len(set(ids)) != len(ids):
        raise ValueError("episode ids must be unique in one ROS run (results are matched by id)")
    ros2 = shutil.which("ros2")
    if ros2 is None:
        raise RosRunError("`ros2` is not on PATH: run `source ros2_ws/install/setup.bash` first")

    tmp = None
    if cfg.log_dir:
        work = Path(cfg.log_dir)
        work.mkdir(parents=True, exist_ok=True)
    else:
        tmp = tempfile.TemporaryDirectory(prefix="uesf_ros_run_")
        work = Path(tmp.name)
    episode_file = work / "episodes.jsonl"
    episode_file.write_text("".join(s.to_json().replace("\n", " ") + "\n" for s in specs))

    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    if cfg.domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(int(cfg.domain_id))
    domain = int(env.get("ROS_DOMAIN_ID", "0") or 0)
    policy_env = dict(env)
    if cfg.policy_threads is not None:
        policy_env["OMP_NUM_THREADS"] = policy_env["MKL_NUM_THREADS"] = str(cfg.policy_threads)

    steps = len(specs) * (cfg.seek_budget + cfg.follow_steps)
    timeout = cfg.timeout_s if cfg.timeout_s is not None else STARTUP_BUDGET_S + steps * STEP_BUDGET_S

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("uesf_ros_runner", context=ctx)
    results: dict[str, dict] = {}
    started: dict[str, float] = {}
    by_id = {s.episode_id: s for s in specs}
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)

    def on_event(msg: String) -> None:
        try:
            event = parse_episode_event(msg)
        except ValueError:
            return
        eid = event.get("episode_id")
        if eid not in by_id or eid in results:
            return
        if event.get("event") == "start":
            started[eid] = time.perf_counter()
        elif event.get("event") == "end":
            # The in-process runner's shape: evaluator result + instruction + wall_s.
            result = dict(event["metrics"])
            result["instruction"] = by_id[eid].instruction
            t0 = started.get(eid)
            result["wall_s"] = round(time.perf_counter() - t0, 3) if t0 is not None else None
            results[eid] = result
            if progress is not None:
                progress(event)

    node.create_subscription(String, "/uesf/episode", on_event, qos)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    procs: list[_Proc] = []
    failure = None
    try:
        bridge = _Proc(bridge_command(ros2, episode_file, cfg), work / "bridge.log", env)
        procs.append(bridge)
        if cfg.safety:
            procs.append(_Proc(monitor_command(ros2, cfg), work / "monitor.log", env))
        policy = _Proc(policy_command(ros2, cfg), work / "policy.log", policy_env)
        procs.append(policy)
        deadline = time.monotonic() + timeout
        while len(results) < len(specs):
            executor.spin_once(timeout_sec=0.1)
            dead = next((p for p in procs[1:] if p.poll() is not None), None)
            if dead is not None:
                failure = (f"the {dead.log.stem} node exited (code {dead.poll()}) before the "
                           "run ended")
                break
            if bridge.poll() is not None:
                # Its last end events may still be in flight: drain a moment.
                drain = time.monotonic() + 2.0
                while len(results) < len(specs) and time.monotonic() < drain:
                    executor.spin_once(timeout_sec=0.1)
                if len(results) < len(specs):
                    failure = (f"the bridge exited (code {bridge.poll()}) after "
                               f"{len(results)}/{len(specs)} episodes")
                break
            if time.monotonic() > deadline:
                failure = (f"timed out after {timeout:.0f} s with {len(results)}/{len(specs)} "
                           "episodes done")
                break
    finally:
        for p in reversed(procs):
            p.stop()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    if failure:
        logs = "\n".join(f"  {p.log.name} ({' '.join(p.args[:4])}):\n{_tail(p.log)}" for p in procs)
        if tmp is not None:
            logs += "\n  (logs were in a temporary directory; pass log_dir to keep them)"
            tmp.cleanup()
        raise RosRunError(f"ROS run failed: {failure}\n{logs}")
    if tmp is not None:
        tmp.cleanup()
    return [results[i] for i in ids]

