"""The one way to run episodes over DDS: ``EpisodeRun``, and ``bench --ros`` on it.

``EpisodeRun`` holds the `ros2 run` children of one run (``procs.ChildProcess``,
each in its own process group, its log in ``WORK/NAME.log``) and a collector
node with its own rclpy context that takes the start and end events on
/uesf/episode.  ``collect`` spins until every expected episode has ended, a
node other than the bridge exits, the bridge exits with episodes missing, or
time runs out; ``close`` stops the children in STOP_ORDER.  ``ros2 run
uesf_bringup sim`` (the launch order, the recorder, the dropout relay) and
``run_episodes_ros`` below both drive it.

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

This is a ROS tool, imported by the plain-Python bench: rclpy and the message
modules are imported only when an ``EpisodeRun`` is made.
"""
from __future__ import annotations

import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Sequence

from ..task.metrics import FOLLOW_STEPS, SEEK_BUDGET
from .procs import ChildProcess

# Wall seconds allowed for both nodes to start (torch + checkpoint, MuJoCo).
STARTUP_BUDGET_S = 120.0
# Wall seconds allowed per simulated control step (policy step + render +
# DDS round trip on a busy 2-core CPU, with a wide margin).
STEP_BUDGET_S = 0.5
# Wall seconds to drain in-flight end events after the bridge exited.
DRAIN_S = 2.0
# Wall seconds the collector's executor waits per pass.
SPIN_S = 0.05
# The child whose exit ends a run: it exits by itself after its last episode.
BRIDGE = "bridge"
# Children are stopped in this order: the bridge (done), the policy, the collision
# monitor (so the last /cmd_vel is its zero), the recorder last (so that zero is
# in the bag and the bag is closed); any other child after them, newest first.
STOP_ORDER = (BRIDGE, "policy", "monitor", "record")


# safety: the policy's /cmd_vel is remapped here; the collision monitor reads it.
SAFETY_CMD_IN_TOPIC = "/cmd_vel_in"


class RosRunError(RuntimeError):
    """The ROS run did not complete; the message says why (run_episodes_ros: and quotes the logs)."""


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


class EpisodeRun:
    """One run of episodes through `ros2 run` children, its events collected over DDS.

    work: the folder for the children's logs.  env: their environment (a
    child's own with ``launch(..., env=)``).  node_name: the collector node's.
    expected: how many episodes end the run (None: the ``total`` of the first
    start event).  episode_ids: the ids to collect (None: any).  domain_id:
    the collector's ROS domain (None: the environment's).  on_start / on_end:
    called once per episode with its first start / end event.

    A context manager: leaving it stops the children (``codes`` then holds
    their exit codes) and shuts the collector's context down.
    """

    def __init__(self, work: Path, env: dict, *, node_name: str, expected: int | None = None,
                 episode_ids: Iterable[str] | None = None, domain_id: int | None = None,
                 on_start: Callable[[dict], None] | None = None,
                 on_end: Callable[[dict], None] | None = None):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import String

        from .conversions import parse_episode_event

        self.work, self.env, self.expected = Path(work), env, expected
        self._ids = set(episode_ids) if episode_ids is not None else None
        self._on_start, self._on_end = on_start, on_end
        self._parse = parse_episode_event
        self.children: dict[str, ChildProcess] = {}
        self.starts: dict[str, dict] = {}           # episode id -> first start event, arrival order
        self.ends: dict[str, dict] = {}             # episode id -> first end event, arrival order
        self.start_times: dict[str, float] = {}     # time.perf_counter() at each
        self.end_times: dict[str, float] = {}
        self.codes: dict[str, int | None] = {}
        self._rclpy = rclpy
        self._ctx = Context()
        rclpy.init(context=self._ctx, **({} if domain_id is None else {"domain_id": domain_id}))
        self.node = rclpy.create_node(node_name, context=self._ctx)
        # The bridge latches its events (reliable, transient local): a late collector gets them.
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.node.create_subscription(String, "/uesf/episode", self._on_event, qos)
        self._executor = SingleThreadedExecutor(context=self._ctx)
        self._executor.add_node(self.node)

    def __enter__(self) -> "EpisodeRun":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _on_event(self, msg) -> None:
        try:
            event = self._parse(msg)
        except ValueError:
            return
        eid = event.get("episode_id")
        if not isinstance(eid, str) or (self._ids is not None and eid not in self._ids):
            return
        kind = event.get("event")
        if kind == "start" and eid not in self.starts:
            self.starts[eid], self.start_times[eid] = event, time.perf_counter()
            if self._on_start is not None:
                self._on_start(event)
        elif kind == "end" and eid not in self.ends:
            self.ends[eid], self.end_times[eid] = event, time.perf_counter()
            if self._on_end is not None:
                self._on_end(event)

    # ------------------------------------------------------------- children
    def launch(self, name: str, args: Sequence[str], env: dict | None = None) -> ChildProcess:
        """Start a child, its output in WORK/NAME.log."""
        child = ChildProcess(args, self.work / f"{name}.log", name=name,
                             env=self.env if env is None else env, signal_group=True)
        self.children[name] = child
        return child

    def wait_ready(self, name: str, text: str, timeout: float, also: str | None = None) -> None:
        """Wait for ``text`` in a child's log; RosRunError if it (or child ``also``) exits first
        or ``timeout`` wall seconds pass.  Events that arrive meanwhile wait in DDS."""
        child, other = self.children[name], self.children.get(also) if also else None
        if child.wait_for(text, timeout, alive=lambda: other is None or other.poll() is None):
            return
        if child.poll() is None and other is not None and other.poll() is not None:
            raise RosRunError(f"the {other.name} process exited (code {other.poll()}) during start-up")
        state = f"exited {child.poll()}" if child.poll() is not None else "timeout"
        raise RosRunError(f"the {name} process did not report '{text}' ({state})")

    def log_tails(self) -> str:
        return "\n".join(f"  {c.name} ({c.log}):\n{c.tail()}" for c in self.children.values())

    # ------------------------------------------------------------- events
    @property
    def total(self) -> int | None:
        """The episodes that end the run: ``expected``, else what the first start event says."""
        if self.expected:
            return self.expected
        first = next(iter(self.starts.values()), None)
        return first.get("total") if first else None

    def done(self) -> bool:
        total = self.total
        return bool(total) and len(self.ends) >= total

    def _progress(self) -> str:
        return f"{len(self.ends)}/{self.total or '?'} episode(s)"

    def collect(self, timeout: float, check: Callable[[], str | None] | None = None) -> str | None:
        """Spin until the run is done; None, or what ended it early.

        Early ends: a child other than the bridge exits, ``check()`` names a
        problem, the bridge exits with episodes missing (after DRAIN_S for
        end events in flight), or ``timeout`` wall seconds pass.
        """
        deadline = time.monotonic() + timeout
        while True:
            self._executor.spin_once(timeout_sec=SPIN_S)
            if self.done():
                return None
            dead = next((c for n, c in self.children.items() if n != BRIDGE and c.poll() is not None),
                        None)
            if dead is not None:
                return f"the {dead.name} node exited (code {dead.poll()}) before the run ended"
            problem = check() if check is not None else None
            if problem:
                return problem
            bridge = self.children.get(BRIDGE)
            if bridge is not None and bridge.poll() is not None:
                drain = time.monotonic() + DRAIN_S
                while not self.done() and time.monotonic() < drain:
                    self._executor.spin_once(timeout_sec=SPIN_S)
                if self.done():
                    return None
                return f"the bridge exited (code {bridge.poll()}) after {self._progress()}"
            if time.monotonic() > deadline:
                return f"timed out after {timeout:.0f} s with {self._progress()} done"

    def close(self) -> dict[str, int | None]:
        """Stop the children (STOP_ORDER, then the rest newest first); their exit codes."""
        names = [n for n in STOP_ORDER if n in self.children]
        names += [n for n in reversed(list(self.children)) if n not in names]
        try:
            for name in names:
                self.codes[name] = self.children[name].stop()
        finally:
            self._executor.shutdown()
            self.node.destroy_node()
            self._rclpy.try_shutdown(context=self._ctx)
        return self.codes


def run_episodes_ros(specs: Sequence, cfg: RosRunConfig | None = None,
                     progress: Callable[[dict], None] | None = None) -> list[dict]:
    """Run ``specs`` (EpisodeSpecs) through the real nodes; per-episode metrics in order.

    ``progress`` is called with each end event as it arrives.  Raises
    RosRunError (with the nodes' log tails) if a node fails or time runs out.
    """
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

    with EpisodeRun(work, env, node_name="uesf_ros_runner", expected=len(specs), episode_ids=ids,
                    domain_id=domain, on_end=progress) as run:
        run.launch(BRIDGE, bridge_command(ros2, episode_file, cfg))
        if cfg.safety:
            run.launch("monitor", monitor_command(ros2, cfg))
        run.launch("policy", policy_command(ros2, cfg), env=policy_env)
        failure = run.collect(timeout)
    if failure:
        logs = run.log_tails()
        if tmp is not None:
            logs += "\n  (logs were in a temporary directory; pass log_dir to keep them)"
            tmp.cleanup()
        raise RosRunError(f"ROS run failed: {failure}\n{logs}")
    if tmp is not None:
        tmp.cleanup()
    return [_result(run, spec) for spec in specs]


def _result(run: EpisodeRun, spec) -> dict:
    """The in-process runner's shape: evaluator result + instruction + wall_s."""
    eid = spec.episode_id
    result = dict(run.ends[eid]["metrics"])
    result["instruction"] = spec.instruction
    t0 = run.start_times.get(eid)
    result["wall_s"] = round(run.end_times[eid] - t0, 3) if t0 is not None else None
    return result
