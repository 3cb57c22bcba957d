"""The bridge node's logic without ROS: configuration, episode selection, the
command watchdog, the lockstep handshake and one simulated episode (on the
step loop of task/rollout.py).

``bridge_node.py`` is a thin adapter around these (messages in, a call,
messages out); everything here is plain Python and is tested without rclpy.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..task import episodes
from ..task.metrics import FOLLOW_STEPS, SEEK_BUDGET, EpisodeLimitsConfig
from ..task.rollout import Action, Episode, StepHook
from ..world.scan import LaserScanner
from ..world.world import MAX_RENDER_SIZE  # (H, W); World accepts up to twice it

MODES = ("realtime", "lockstep")
SPLITS = ("train", "val", "test")
SETTINGS = ("single", "multi")

# The policy's input size (tiny preset): the bridge renders at it by default so
# no resize is needed; 640x480 is the robot-like size used when asked.
DEFAULT_IMAGE_WIDTH = 128
DEFAULT_IMAGE_HEIGHT = 128
# ros-interfaces.md: no command for 0.5 s -> the robot stops.
DEFAULT_CMD_TIMEOUT_S = 0.5
# Lockstep: wall seconds without a command for the latest image before the
# bridge re-publishes it (the policy may have missed it).  Generous: the first
# policy step can include model warm-up.
DEFAULT_LOCKSTEP_TIMEOUT_S = 5.0
# Lockstep: wall seconds without any command for the latest image (re-publishes
# included) after which the policy counts as gone: the episode ends with an
# error event and the bridge exits non-zero (docs/bridge.md).
DEFAULT_POLICY_TIMEOUT_S = 30.0
# Lockstep: wall seconds between publishing an episode's instruction and its
# first image, so the policy has reset its window before the first frame.
DEFAULT_INSTRUCTION_SETTLE_S = 0.3
NS_PER_S = 1_000_000_000


def _load_malloc_trim():
    """glibc's ``malloc_trim``, or None where the C library has none (musl, macOS)."""
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim
    except (OSError, AttributeError):
        return None


_MALLOC_TRIM = _load_malloc_trim()


def release_freed_memory() -> bool:
    """Hand the heap's free pages back to the system (glibc ``malloc_trim(0)``); False where unavailable.

    Every episode builds a world (MuJoCo model and data, an MjrContext, scene buffers) and frees it
    at its end.  The freed memory stays in glibc's heap, fragmented, so a long-running bridge's RSS
    creeps up over dozens of episodes although nothing leaks: 24 test episodes of 80 steps at
    640 x 480 in one process grew 9.6 MB after the fifth, and 0.0 with this call after each close
    (at most 1.2 ms per call on this project's CPU).  The bridge node calls it before it builds
    the next episode, once nothing holds the last one's world and its cycles are collected (with
    the world still referenced, the bridge alone grew 9-10 MB in 4 min; freed first, 1.9 MB).
    """
    if _MALLOC_TRIM is None:
        return False
    _MALLOC_TRIM(0)
    return True


class BridgeConfigError(ValueError):
    """A bad parameter value or combination; the message says how to fix it."""


class EpisodeSelectionError(ValueError):
    """Unknown episode id or malformed episode file; the message is one line."""


@dataclass
class BridgeConfig:
    """Everything the bridge node reads from its parameters.

    Episode choice (exactly one source): ``episode_file`` (JSONL, one
    EpisodeSpec JSON per line, or a JSON list of them / one object), else
    ``episode_ids`` (ids as ``EpisodeSpec.episode_id`` prints them), else
    ``num_episodes`` generated episodes of ``split``/``setting`` starting at
    ``episode_index``.
    """

    # --- mode ---
    mode: str = "realtime"                   # realtime | lockstep
    real_time_factor: float = 1.0            # realtime: sim seconds per wall second
    cmd_timeout_s: float = DEFAULT_CMD_TIMEOUT_S
    lockstep_timeout_s: float = DEFAULT_LOCKSTEP_TIMEOUT_S
    policy_timeout_s: float = DEFAULT_POLICY_TIMEOUT_S
    instruction_settle_s: float = DEFAULT_INSTRUCTION_SETTLE_S
    # --- episodes ---
    split: str = "test"
    setting: str = "single"
    episode_index: int = 0
    episode_ids: tuple[str, ...] = ()
    episode_file: str = ""
    num_episodes: int = 1
    seek_budget: int = SEEK_BUDGET           # S_max; lower only for short test episodes
    follow_steps: int = FOLLOW_STEPS         # F; lower only for short test episodes
    exit_on_done: bool = True
    # --- camera ---
    image_width: int = DEFAULT_IMAGE_WIDTH
    image_height: int = DEFAULT_IMAGE_HEIGHT

    def __post_init__(self):
        self.episode_ids = tuple(str(e).strip() for e in self.episode_ids if str(e).strip())
        if self.mode not in MODES:
            raise BridgeConfigError(f"mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        if self.split not in SPLITS:
            raise BridgeConfigError(f"split must be one of {', '.join(SPLITS)}, got {self.split!r}")
        if self.setting not in SETTINGS:
            raise BridgeConfigError(
                f"setting must be one of {', '.join(SETTINGS)}, got {self.setting!r}")
        for name in ("real_time_factor", "cmd_timeout_s", "lockstep_timeout_s", "policy_timeout_s"):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value > 0.0):
                raise BridgeConfigError(f"{name} must be a finite number > 0, got {value}")
        if not (math.isfinite(self.instruction_settle_s) and self.instruction_settle_s >= 0.0):
            raise BridgeConfigError(
                f"instruction_settle_s must be >= 0, got {self.instruction_settle_s}")
        if self.episode_index < 0:
            raise BridgeConfigError(f"episode_index must be >= 0, got {self.episode_index}")
        if self.num_episodes < 1:
            raise BridgeConfigError(f"num_episodes must be >= 1, got {self.num_episodes}")
        for name in ("seek_budget", "follow_steps"):
            if int(getattr(self, name)) < 1:
                raise BridgeConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name, most in (("image_height", 2 * MAX_RENDER_SIZE[0]),
                           ("image_width", 2 * MAX_RENDER_SIZE[1])):
            value = int(getattr(self, name))
            if not 1 <= value <= most:
                raise BridgeConfigError(f"{name} must be in 1..{most} px, got {value}")
        if self.episode_file and self.episode_ids:
            raise BridgeConfigError(
                "give episodes either by episode_file or by episode_ids, not both")


# --- episode selection ---------------------------------------------------------

def load_episode_file(path: str | Path) -> list:
    """JSONL (one EpisodeSpec JSON per line) or JSON (a list of specs, or one spec)."""
    p = Path(path).expanduser()
    if not p.is_file():
        raise EpisodeSelectionError(f"episode_file {str(p)!r} does not exist or is not a file")
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise EpisodeSelectionError(f"episode_file {str(p)!r} cannot be read: {exc}") from None
    stripped = text.strip()
    if not stripped:
        raise EpisodeSelectionError(f"episode_file {str(p)!r} is empty: it needs at least one "
                                    "EpisodeSpec (make them with `ros2 run uesf_sim_bridge "
                                    "make_episodes`)")
    records: list[tuple[str, Any]] = []
    try:
        whole = json.loads(stripped)
        items = whole if isinstance(whole, list) else [whole]
        records = [(f"item {i + 1}", item) for i, item in enumerate(items)]
    except json.JSONDecodeError:
        for lineno, line in enumerate(text.splitlines(), start=1):
            if not line.strip():
                continue
            try:
                records.append((f"line {lineno}", json.loads(line)))
            except json.JSONDecodeError as exc:
                raise EpisodeSelectionError(
                    f"episode_file {str(p)!r} line {lineno} is not valid JSON ({exc.msg}); "
                    "expected one EpisodeSpec JSON object per line") from None
    if not records:
        raise EpisodeSelectionError(f"episode_file {str(p)!r} holds no episodes")
    specs = []
    for where, item in records:
        if not isinstance(item, dict):
            raise EpisodeSelectionError(
                f"episode_file {str(p)!r} {where} is not a JSON object (an EpisodeSpec)")
        try:
            spec = episodes.EpisodeSpec.from_dict(item)
            # Everything a run needs, checked now: a bad episode stops the bridge at
            # start-up, never when its turn comes mid-run.
            episodes.validate_episode(spec)
            specs.append(spec)
        except Exception as exc:  # the spec's own validation: report it in one line
            reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise EpisodeSelectionError(
                f"episode_file {str(p)!r} {where} is not a valid EpisodeSpec: {reason}") from None
    return specs


def resolve_episode_id(episode_id: str):
    """An id as ``EpisodeSpec.episode_id`` prints it (SPLIT-SETTING-INDEX) -> the EpisodeSpec."""
    try:
        split, setting, index = episodes.parse_episode_id(episode_id)
        return episodes.generate_episode(split, setting, index)
    except ValueError as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise EpisodeSelectionError(f"unknown episode id {episode_id!r}: {reason}") from None


def select_episodes(cfg: BridgeConfig) -> list:
    """The EpisodeSpecs the bridge will run, in order (EpisodeSelectionError if bad)."""
    if cfg.episode_file:
        return load_episode_file(cfg.episode_file)
    if cfg.episode_ids:
        return [resolve_episode_id(e) for e in cfg.episode_ids]
    specs = []
    for index in range(cfg.episode_index, cfg.episode_index + cfg.num_episodes):
        try:
            specs.append(episodes.generate_episode(cfg.split, cfg.setting, index))
        except ValueError as exc:
            reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise EpisodeSelectionError(
                f"cannot generate episode {cfg.split}/{cfg.setting}/{index}: {reason}") from None
    return specs


# --- the command watchdog ------------------------------------------------------

@dataclass
class CommandWatchdog:
    """Holds the latest (v, omega); after ``timeout_s`` without a new one it says stop.

    Times are seconds on any monotonic clock the caller chooses (the node uses
    the wall clock in realtime mode).
    """

    timeout_s: float
    v: float = 0.0
    omega: float = 0.0
    last_time: float | None = None
    expired: bool = True

    def update(self, v: float, omega: float, now: float) -> None:
        self.v, self.omega, self.last_time = float(v), float(omega), float(now)
        self.expired = False

    def command(self, now: float) -> tuple[float, float]:
        """The command to apply at ``now``: the latest one, or (0, 0) once stale."""
        if self.last_time is None or now - self.last_time >= self.timeout_s:
            self.expired = True
            return 0.0, 0.0
        return self.v, self.omega

    def just_expired(self, now: float) -> bool:
        """True exactly once per silence: the first call after the timeout passed."""
        was = self.expired
        self.command(now)
        return self.expired and not was


# --- the lockstep handshake ----------------------------------------------------

@dataclass
class LockstepGate:
    """Lockstep handshake: one command per published frame.

    The bridge publishes frame k (``published``) and then waits: the first
    command that arrives afterwards is the answer to frame k (``offer`` returns
    True) and the simulation steps once; commands arriving while no frame is
    pending are ignored.  A stamped command (TwistStamped) whose stamp is
    non-zero and older than frame k's stamp answers an earlier frame and is
    ignored too.  If nothing arrives for ``timeout_s`` wall seconds,
    ``due_republish`` says to publish frame k again (same stamp); once nothing
    has answered frame k for ``give_up_s`` since it was first published,
    ``policy_gone`` says the policy is gone.
    """

    timeout_s: float
    give_up_s: float = math.inf
    pending: bool = False
    frame_stamp_ns: int = 0
    published_at: float = 0.0
    pending_since: float = 0.0
    republished: int = 0
    ignored: int = 0

    def published(self, stamp_ns: int, now: float) -> None:
        self.pending, self.frame_stamp_ns, self.published_at = True, int(stamp_ns), float(now)
        self.pending_since = float(now)

    def policy_gone(self, now: float) -> bool:
        return self.pending and now - self.pending_since >= self.give_up_s

    def offer(self, stamp_ns: int | None = None) -> bool:
        if not self.pending or (stamp_ns and stamp_ns < self.frame_stamp_ns):
            self.ignored += 1
            return False
        self.pending = False
        return True

    def due_republish(self, now: float) -> bool:
        if self.pending and now - self.published_at >= self.timeout_s:
            self.published_at = float(now)
            self.republished += 1
            return True
        return False


# --- one simulated episode -----------------------------------------------------

@dataclass
class SimEpisode:
    """One episode in the MuJoCo world as the bridge runs it: frame, step, lidar, start/end events.

    The steps are the step loop's (task/rollout.py, bench's and gen_data's too): ``frame``
    renders frame k, a command answers it, ``step`` applies it for 0.1 s and the evaluator
    scores the new state and says whether the episode ended.  The node calls ``frame``
    when it publishes frame k and ``step`` on the command that answers it.
    """

    spec: Any
    image_size: tuple[int, int]              # (H, W)
    seek_budget: int = SEEK_BUDGET
    follow_steps: int = FOLLOW_STEPS
    number: int = 0                          # position in the bridge's list (0-based)
    total: int = 1                           # length of the bridge's list
    scan_config: Any = None                  # scan.LaserScanConfig; None = the default lidar
    hooks: tuple[StepHook, ...] = ()         # per-step hooks of the loop (tests record the trajectory)
    episode: Episode = field(init=False)
    world: Any = field(init=False)
    evaluator: Any = field(init=False)

    def __post_init__(self):
        self.episode = Episode(self.spec, image_size=tuple(self.image_size),
                               limits=EpisodeLimitsConfig(seek_budget=self.seek_budget, follow_steps=self.follow_steps),
                               hooks=self.hooks)
        self.world, self.evaluator = self.episode.world, self.episode.evaluator
        self.scanner = LaserScanner(self.world, self.scan_config)
        self.start_pose = tuple(float(v) for v in self.world.robot_pose())

    @property
    def steps(self) -> int:
        return self.episode.steps

    @property
    def done(self) -> bool:
        return self.episode.done

    @property
    def dt(self) -> float:
        return self.episode.dt

    @property
    def dt_ns(self) -> int:
        return int(round(self.world.dt * NS_PER_S))

    def frame(self):
        """(H, W, 3) uint8 RGB from the robot camera: frame k, the same array until ``step``."""
        return self.episode.observe()

    def scan(self):
        """(N,) float32 ranges of the simulated lidar in the current state (scan.py)."""
        return self.scanner.scan()

    def step(self, v: float, omega: float) -> bool:
        """Apply one command, the answer to the latest ``frame``, for one control period; returns done."""
        return self.episode.step(Action(float(v), float(omega)))

    def abort(self) -> None:
        self.episode.abort()

    def close(self) -> None:
        """Free the renderer's GL context now (not at interpreter exit, when EGL is gone)."""
        self.episode.close()

    def start_event(self) -> dict:
        spec = self.spec
        return {
            "event": "start",
            "episode_id": spec.episode_id,
            "split": getattr(spec, "split", None),
            "setting": getattr(spec, "setting", None),
            "instruction": spec.instruction,
            "seed": getattr(spec, "seed", None),
            "number": self.number,
            "total": self.total,
            "image_size": list(self.image_size),
            "seek_budget": self.seek_budget,
            "follow_steps": self.follow_steps,
            "num_people": len(getattr(spec, "people", []) or []),
        }

    def error_event(self, reason: str) -> dict:
        """The end event of an episode stopped by a fault: outcome aborted, with the reason."""
        self.abort()
        return {**self.end_event(), "error": reason}

    def end_event(self) -> dict:
        metrics = self.evaluator.result()
        return {
            "event": "end",
            "episode_id": self.spec.episode_id,
            "split": getattr(self.spec, "split", None),
            "setting": getattr(self.spec, "setting", None),
            "outcome": metrics["outcome"],
            "number": self.number,
            "total": self.total,
            "last": self.number == self.total - 1,
            "metrics": metrics,
        }
