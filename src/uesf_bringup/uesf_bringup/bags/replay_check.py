"""`ros2 run uesf_bringup replay_check BAG [--checkpoint DIR] [--tolerance T]`: replay regression.

Plain Python, no DDS: reads the camera frames and the instruction from an
episode bag, feeds them through PolicyRuntime in-process, in the order the
policy node saw them, and compares what the runtime produces with what the node
published (commands, phase, router weights, waypoints).  Prints the first
divergence (time, topic, expected, got) and exits 1 on a mismatch, 0 when every
tick matches, 2 on bad input.

How bag messages map to the node's control ticks (uesf_policy_node.ros.node):
every tick publishes exactly one /cmd_vel and one /uesf/phase, and unless idle
one /uesf/router_weights and one /uesf/waypoints (stamped with the /clock value
that fired the tick).  DDS keeps the order within a topic but not across
topics (under load a tick's phase can be recorded after the next tick's
command), so ticks are rebuilt by index per topic: the k-th command with the
k-th phase, the j-th non-idle tick with the j-th router weights and waypoints.
Receive times only place the leading messages of a topic the recorder
subscribed to a tick or more before another (and then only as many as that
topic holds more); the non-idle ticks before a late topic's first message are
not compared on that topic, and any other difference in count is a BagError
(the recording lost messages).
A tick with phase 'idle' ran no model (no instruction, no image for
image_timeout_s, non-finite output) and must command zero.  Any other tick
stepped the model iff a camera frame newer than the last used one had arrived
before the tick started - the recorder saw the tick's /clock message when the
node did, so the frames recorded before it are the frames the node had - and
otherwise held its last output.  A new instruction resets the window, and only
a frame that arrives after it starts the new one.

A node that lags (a loaded CPU: its tick runs a while after the /clock that
fired it) can take a frame that the recorder saw after that /clock, or miss
one it saw before.  Where the timing's frame does not reproduce a tick, the
check tries the other frames the node could have had (newer than its last
one, seen by the recorder up to half a tick after the tick's outputs, or none:
a hold) and keeps the first that reproduces the tick; the summary says how
many ticks took such a frame (at most MAX_FRAME_RACES per bag, each a pass over
the bag).  A changed model reproduces no tick with any frame and is flagged at
its first divergence as before.

Given those choices, which frame each model step uses follows from the bag's
timing, never from the model's outputs, so the check first plans every step of the bag and
then runs them in batches (--batch, default DEFAULT_BATCH): the frames of the
next `batch` steps of an episode go through the vision towers together
(PolicyRuntime.encode_frames) and their windows through the backbone together
(PolicyRuntime.steps_from_tokens), which equals PolicyRuntime.step frame by
frame within float32 summation order (~1e-7 here, tests/unit/policy_node/test_runtime.py).
--batch 1 calls PolicyRuntime.step for every frame, the node's own path.
Ticks are still checked one by one, in order, and the check stops at the first
divergence; a batch is computed when its first step is checked.

Tolerances (absolute): commands and router weights DEFAULT_TOL, waypoints
DEFAULT_TOL metres / radians; the phase must be equal unless the router is
within the tolerance of a tie.
"""
from __future__ import annotations

import argparse
import bisect
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from uesf_policy_node import conversions

from ..topics import CAMERA_TOPIC, CLOCK_TOPIC, CMD_TOPIC, INSTRUCTION_TOPIC, PHASE_TOPIC, ROUTER_TOPIC, WAYPOINTS_TOPIC
from .format import BagError, checkpoint_hash
from .reader import BagReader

# Absolute tolerance for v [m/s], omega [rad/s], p_seek/p_follow and waypoints
# [m, rad].  The same CPU and torch give bit-equal results; other BLAS builds
# or thread counts differ in float32 summation order by ~1e-6, far below this,
# while a changed model or controller moves commands by >1e-2.
DEFAULT_TOL = 1e-3
PHASE_IDLE = "idle"
# Two streams' first messages more than half a control period apart [ns]
# belong to different ticks.
HALF_TICK_NS = 50_000_000
# Model steps computed together (vision batch and backbone batch); 1 = PolicyRuntime.step
# per frame.  Same value as uesf_policy_node.runtime.OFFLINE_BATCH (not imported here, so
# that bad input fails before torch is imported).
DEFAULT_BATCH = 16
# Ticks per bag whose frame may be taken from the recorded outputs rather than from the
# timing (a lagging node; see ReplayChecker.run); each costs a pass over the bag.
MAX_FRAME_RACES = 20


@dataclass(frozen=True)
class ToleranceConfig:
    cmd: float = DEFAULT_TOL        # v [m/s] and omega [rad/s]
    weights: float = DEFAULT_TOL    # p_seek, p_follow
    waypoints: float = DEFAULT_TOL  # x, y [m], theta [rad]

    def __post_init__(self):
        for name in ("cmd", "weights", "waypoints"):
            value = getattr(self, name)
            if not (value >= 0 and math.isfinite(value)):
                raise ValueError(f"tolerance {name}={value}: give a finite value >= 0")


# Deprecated alias of ToleranceConfig, kept for one release (configuration classes are *Config).
Tolerances = ToleranceConfig


@dataclass
class Divergence:
    t_s: float
    tick: int
    topic: str
    field: str
    expected: object   # what the bag holds (the node at recording time)
    got: object        # what the runtime produces now

    def line(self) -> str:
        def fmt(x):
            return f"{x:.6f}" if isinstance(x, float) else repr(x)
        return (f"first divergence at t={self.t_s:.3f} s (tick {self.tick}) on {self.topic} "
                f"{self.field}: expected {fmt(self.expected)} (bag), got {fmt(self.got)} (runtime)")


@dataclass
class CheckReport:
    bag: Path
    ticks: int = 0
    steps: int = 0
    idle_ticks: int = 0
    episodes: int = 0
    max_err: dict = field(default_factory=lambda: {"cmd": 0.0, "weights": 0.0, "waypoints": 0.0})
    divergence: Divergence | None = None
    elapsed_s: float = 0.0
    dt: float = 0.1
    checkpoint: str = ""
    checkpoint_note: str = ""
    frame_races: int = 0     # ticks whose frame came from the recorded outputs, not the timing

    @property
    def ok(self) -> bool:
        return self.divergence is None

    @property
    def realtime_factor(self) -> float:
        """Episode time the model steps cover / wall time the check took."""
        return self.steps * self.dt / self.elapsed_s if self.elapsed_s > 0 else float("inf")

    def summary(self, tol: ToleranceConfig) -> str:
        errs = ", ".join(f"{k} {v:.2e}" for k, v in self.max_err.items())
        races = (f", {self.frame_races} with a frame other than the timing's (a lagging node)"
                 if self.frame_races else "")
        return (f"{self.ticks} ticks ({self.steps} model steps, {self.idle_ticks} idle{races}) in "
                f"{self.episodes} episode(s); max |error| {errs} (tolerance cmd {tol.cmd:g}, "
                f"weights {tol.weights:g}, waypoints {tol.waypoints:g}); {self.steps} steps in "
                f"{self.elapsed_s:.2f} s = {self.realtime_factor:.1f}x real time")


@dataclass
class _Tick:
    t_ns: int
    cmd: tuple[float, float]
    frame_seq: int
    frame: object            # the newest camera message (rosbags object) at the tick
    phase: str | None = None
    weights: tuple[float, float] | None = None
    waypoints: np.ndarray | None = None   # (M, 3) x, y, theta
    stamp_ns: int | None = None           # header stamp of the tick's outputs (node clock)
    unrecorded: set = field(default_factory=set)   # output topics the recorder had not subscribed yet


def _trim_leading(a: list, b: list) -> None:
    """Drop the leading messages only one of two every-tick streams holds (the recorder
    subscribed to them a tick or more apart): at most as many as it holds more than the other,
    and only those received over half a tick before the other's first.  Equal counts are never
    trimmed: a stalled recorder takes one topic's queue long before the other's, so receive
    times alone do not tell which tick a message belongs to."""
    while len(a) > len(b) and b and a[0][0] < b[0][0] - HALF_TICK_NS:
        a.pop(0)
    while len(b) > len(a) and a and b[0][0] < a[0][0] - HALF_TICK_NS:
        b.pop(0)


def _stamp_ns(stamp) -> int:
    """builtin_interfaces/Time (or rosgraph Clock.clock) -> ns."""
    return int(stamp.sec) * 10**9 + int(stamp.nanosec)


def image_to_rgb(img) -> np.ndarray:
    """A decoded sensor_msgs/Image -> (H, W, 3) uint8 RGB (contiguous), by the policy node's
    own conversion; a frame the node would drop is a BagError."""
    try:
        px = conversions.image_to_rgb(img.encoding, img.height, img.width, img.step, img.data)
    except conversions.BadImage as exc:
        raise BagError(f"camera frame cannot be fed to the policy: {exc}") from None
    return np.ascontiguousarray(px)                                         # (H, W, 3)


def _cmd(msg) -> tuple[float, float]:
    twist = getattr(msg, "twist", msg)      # TwistStamped or Twist
    return float(twist.linear.x), float(twist.angular.z)


def _waypoints(path) -> np.ndarray:
    out = []
    for ps in path.poses:
        q = ps.pose.orientation
        out.append((ps.pose.position.x, ps.pose.position.y, 2.0 * math.atan2(q.z, q.w)))
    return np.asarray(out, dtype=float).reshape(-1, 3)          # (M, 3)


def _angle_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs((a - b + math.pi) % (2 * math.pi) - math.pi)


def require_topics(bag: BagReader) -> None:
    """BagError unless the bag holds what a replay check needs."""
    for topic in (CMD_TOPIC, CAMERA_TOPIC, INSTRUCTION_TOPIC):
        if topic not in bag.topics:
            raise BagError(f"bag {bag.path} has no {topic} (it has: "
                           f"{', '.join(sorted(bag.topics))}): record the episode topic set "
                           "with the policy node running")


class ReplayChecker:
    """Walks a bag's messages and checks each control tick against the runtime."""

    def __init__(self, runtime, tol: ToleranceConfig, batch: int = DEFAULT_BATCH):
        self.rt = runtime
        self.tol = tol
        self.batch = max(1, int(batch))

    def run(self, bag: BagReader) -> CheckReport:
        require_topics(bag)
        frames, instructions, ticks, clock_at = self._collect(bag)
        start = time.perf_counter()
        self._t0 = min([t for t, _ in frames[:1]] + [t for t, _ in instructions[:1]]
                       + [k.t_ns for k in ticks[:1]], default=0)
        # Events in the order the node lived them: an instruction at its arrival,
        # a tick at its start (see _anchor).
        events = [(t, 0, i, None) for i, (t, _) in enumerate(instructions)]
        events += [(self._anchor(k, clock_at), 1, i, k) for i, k in enumerate(ticks)]
        events.sort(key=lambda e: (e[0], e[1], e[2]))
        self._frames = frames
        self._frame_times = [t for t, _ in frames]
        overrides: dict[int, int] = {}
        report, race = self._run_once(bag, events, instructions, overrides)
        # A node that lags can take a frame its tick's /clock preceded (or miss one that came
        # before it): where the timing's frame does not reproduce a tick, the other frames the
        # node could have had are tried, and the first that reproduces the tick is kept.
        while race is not None and len(overrides) < MAX_FRAME_RACES:
            index, candidates = race
            for seq in candidates:
                trial = {**overrides, index: seq}
                again, next_race = self._run_once(bag, events, instructions, trial)
                if again.divergence is None or again.divergence.tick > report.divergence.tick:
                    overrides, report, race = trial, again, next_race
                    break
            else:
                break
        report.frame_races = len(overrides)
        report.elapsed_s = time.perf_counter() - start
        if report.ticks == 0:
            raise BagError(f"bag {bag.path} holds no policy ticks (/cmd_vel messages after an "
                           "instruction): was the policy node running while recording?")
        return report

    def _run_once(self, bag, events, instructions, overrides: dict[int, int]):
        """One pass over the events with the frames of `overrides` (tick index -> frame_seq).
        Returns the report and, at a divergence, (tick index, the other frames its node could
        have had) or None."""
        report = CheckReport(bag=bag.path, dt=float(self.rt.config.dt))
        frames, frame_times = self._frames, self._frame_times
        self._plan = (self._plan_steps(events, instructions, frame_times, overrides)
                      if self.batch > 1 else None)
        self._episode, self._results, self._k = -1, [], 0
        self._used_seq, self._result, self._active = None, None, False
        for t_ns, kind, i, tick in events:
            if kind == 0:
                # Only a frame arriving after the instruction starts the new window.
                self._new_episode(instructions[i][1], report,
                                  bisect.bisect_left(frame_times, t_ns))
                continue
            seq = overrides.get(i, bisect.bisect_left(frame_times, t_ns))   # frames strictly before the tick
            tick.frame_seq, tick.frame = seq, (frames[seq - 1][1] if seq else None)
            used, had_result = self._used_seq, self._result is not None
            if not self._finish(tick, report):
                return report, self._race(i, tick, seq, used, had_result, frame_times)
        return report, None

    def _race(self, index, tick, seq, used, had_result, frame_times):
        """The other frames a diverging tick's node could have had: any newer than the last one
        used that the recorder saw less than half a tick after the tick's outputs, nearest to
        the timing's choice first, and holding the last output (no new frame) if there is one."""
        if not self._active or tick.phase in (PHASE_IDLE, None) or used is None:
            return None
        latest = bisect.bisect_left(frame_times, tick.t_ns + HALF_TICK_NS)
        options = [k for k in range(used + 1, latest + 1) if k != seq]
        if had_result and seq != used:
            options.append(used)
        options.sort(key=lambda k: abs(k - seq))
        return (index, options) if options else None

    @staticmethod
    def _plan_steps(events, instructions, frame_times, overrides: dict[int, int]) -> list[list[int]]:
        """The frame (as frame_seq) each model step uses, per episode, in order.

        Mirrors run / _new_episode / _finish, which decide whether a tick steps the model
        from the bag alone (instruction arrivals, recorded phases, frame and tick times).
        Where the check pass would stop (a mid-episode start) the plan simply has no steps.
        """
        episodes: list[list[int]] = []
        active, used = False, None
        for t_ns, kind, i, tick in events:
            if kind == 0:
                if instructions[i][1].strip():
                    episodes.append([])
                    active, used = True, bisect.bisect_left(frame_times, t_ns)
                continue
            if not active or tick.phase == PHASE_IDLE:
                continue
            seq = overrides.get(i, bisect.bisect_left(frame_times, t_ns))
            if seq and seq != used:
                episodes[-1].append(seq)
                used = seq
        return episodes

    def _step(self, tick: "_Tick"):
        """The runtime's StepResult for the tick's frame (the next planned step)."""
        if self._plan is None:
            return self.rt.step(image_to_rgb(tick.frame.decode()))
        planned = self._plan[self._episode]
        if self._k >= len(planned) or planned[self._k] != tick.frame_seq:
            raise RuntimeError(f"replay_check plan out of step at tick t={tick.t_ns} ns: "
                               "this is a bug, rerun with --batch 1")
        if self._k == len(self._results):
            # The next batch of this episode's steps: decode up to the first frame that
            # cannot be fed (it raises its BagError when its own tick comes, as --batch 1).
            images = []
            for seq in planned[self._k:self._k + self.batch]:
                try:
                    images.append(image_to_rgb(self._frames[seq - 1][1].decode()))
                except BagError:
                    if not images:
                        raise
                    break
            tokens = self.rt.encode_frames(images, self.batch)
            self._results += self.rt.steps_from_tokens(tokens, self.batch)
        result = self._results[self._k]
        self._k += 1
        return result

    @staticmethod
    def _anchor(tick: "_Tick", clock_at: dict[int, list[int]]) -> int:
        """Bag time at which the node's tick started.

        A use_sim_time node stamps its outputs with the /clock value that fired
        the tick; the recorder saw that /clock message when the node did, so
        the frames recorded before it are the frames the node had.  Without a
        matching /clock (wall-clock node, no /clock recorded) the tick's first
        output, /cmd_vel, is the anchor.
        """
        # The same /clock value recurs when the bridge restarts physics time for
        # the next episode: take its last arrival before the tick's outputs.
        times = clock_at.get(tick.stamp_ns) if tick.stamp_ns is not None else None
        if times:
            i = bisect.bisect_right(times, tick.t_ns)
            return times[i - 1] if i else times[0]
        return tick.t_ns

    def _collect(self, bag: BagReader):
        """Frames, instructions, the node's ticks and the /clock arrival times.

        Ticks are rebuilt per topic by index, not by arrival order: DDS keeps
        the order within a topic, but under load a tick's /uesf/phase can be
        recorded after the next tick's /cmd_vel.  The node publishes exactly
        one /cmd_vel and one /uesf/phase every tick, and one
        /uesf/router_weights and one /uesf/waypoints every non-idle tick.
        """
        frames: list[tuple[int, object]] = []        # (bag t, BagMessage)
        instructions: list[tuple[int, str]] = []
        clock_at: dict[int, list[int]] = {}           # /clock value [ns] -> bag times (sorted)
        cmds: list[tuple[int, tuple[float, float], int | None]] = []   # (t, (v, w), stamp)
        phases: list[tuple[int, str]] = []
        weights: list[tuple[int, tuple[float, float] | None]] = []   # (t, (p_seek, p_follow))
        paths: list[tuple[int, int, np.ndarray]] = []   # (t, stamp, (M, 3))
        topics = [CAMERA_TOPIC, INSTRUCTION_TOPIC, CMD_TOPIC, PHASE_TOPIC, ROUTER_TOPIC,
                  WAYPOINTS_TOPIC, CLOCK_TOPIC]
        for m in bag.messages([t for t in topics if t in bag.topics]):
            if m.topic == CAMERA_TOPIC:
                frames.append((m.t_ns, m))
                continue
            msg = m.decode()
            if m.topic == CLOCK_TOPIC:
                clock_at.setdefault(_stamp_ns(msg.clock), []).append(m.t_ns)
            elif m.topic == INSTRUCTION_TOPIC:
                instructions.append((m.t_ns, msg.data))
            elif m.topic == CMD_TOPIC:
                stamp = _stamp_ns(msg.header.stamp) if hasattr(msg, "header") else None
                cmds.append((m.t_ns, _cmd(msg), stamp))
            elif m.topic == PHASE_TOPIC:
                phases.append((m.t_ns, msg.data))
            elif m.topic == ROUTER_TOPIC:
                d = list(msg.data)
                weights.append((m.t_ns, (float(d[0]), float(d[1])) if len(d) >= 2 else None))
            elif m.topic == WAYPOINTS_TOPIC:
                paths.append((m.t_ns, _stamp_ns(msg.header.stamp), _waypoints(msg)))
        # The recorder may have subscribed to /cmd_vel and /uesf/phase a tick
        # apart: drop the leading messages only one of them has.
        _trim_leading(cmds, phases)
        ticks = [_Tick(min(t_c, t_p), cmd, 0, None, phase=phase, stamp_ns=stamp)
                 for (t_c, cmd, stamp), (t_p, phase) in zip(cmds, phases)]
        active = [t for t in ticks if t.phase != PHASE_IDLE]
        # /uesf/router_weights and /uesf/waypoints are subscribed apart from /cmd_vel and
        # /uesf/phase: the first non-idle ticks may predate either.  Those ticks are not compared
        # on that topic; any other difference in count is a lost message.  A late subscription
        # shows as the topic's first message arriving with tick ``late``'s outputs, not tick 0's
        # (the tick nearest it in receive time: lockstep ticks can be 25 ms apart in wall time,
        # realtime ones 100 ms).
        for topic, stream in ((WAYPOINTS_TOPIC, paths), (ROUTER_TOPIC, weights)):
            if not stream:
                continue
            late = len(active) - len(stream)
            if late > 0 and min(range(late + 1), key=lambda i: abs(active[i].t_ns - stream[0][0])) == late:
                for tick in active[:late]:
                    tick.unrecorded.add(topic)
                late = 0
            if late != 0:
                raise BagError(f"bag {bag.path}: {len(active)} non-idle ticks but {len(stream)} "
                               f"{topic} messages: the recording lost messages")
        for tick, (_, stamp, wp) in zip((t for t in active if WAYPOINTS_TOPIC not in t.unrecorded), paths):
            tick.stamp_ns = tick.stamp_ns or stamp
            tick.waypoints = wp
        for tick, (_, w) in zip((t for t in active if ROUTER_TOPIC not in t.unrecorded), weights):
            tick.weights = w
        return frames, instructions, ticks, clock_at

    # --- per message -------------------------------------------------------
    def _new_episode(self, text: str, report: CheckReport, frames_before: int) -> None:
        if not text.strip():
            return                    # the node rejects it and keeps its episode
        self.rt.reset(text.strip())
        self._active = True
        self._used_seq, self._result = frames_before, None
        self._episode, self._results, self._k = self._episode + 1, [], 0
        report.episodes += 1

    def _diverge(self, report, tick, topic, fld, expected, got) -> bool:
        t_s = (tick.t_ns - (self._t0 or 0)) / 1e9
        report.divergence = Divergence(t_s, report.ticks, topic, fld, expected, got)
        return False

    def _finish(self, tick: _Tick, report: CheckReport) -> bool:
        """Check one tick; False once a divergence is found."""
        report.ticks += 1
        tol = self.tol
        if not self._active and tick.phase not in (PHASE_IDLE, None):
            raise BagError(
                f"bag {report.bag} starts mid-episode: the policy published phase "
                f"{tick.phase!r} before any instruction in the bag (the recorder subscribed "
                "late); record from before the episode starts (sim --record does)")
        if not self._active or tick.phase == PHASE_IDLE:
            report.idle_ticks += 1
            for name, val in zip(("v", "omega"), tick.cmd):
                if abs(val) > tol.cmd:
                    return self._diverge(report, tick, CMD_TOPIC, f"{name} (idle tick)", val, 0.0)
            return True
        if tick.frame is not None and tick.frame_seq != self._used_seq:
            self._result = self._step(tick)
            self._used_seq = tick.frame_seq
            report.steps += 1
        r = self._result
        if r is None:
            return self._diverge(report, tick, PHASE_TOPIC, "phase", tick.phase,
                                 "idle (no camera frame recorded before this tick)")
        for name, exp, got in (("v", tick.cmd[0], r.v), ("omega", tick.cmd[1], r.omega)):
            err = abs(exp - got)
            report.max_err["cmd"] = max(report.max_err["cmd"], err)
            if not err <= tol.cmd:
                return self._diverge(report, tick, CMD_TOPIC, name, exp, float(got))
        tie = (r.router_weights is not None
               and abs(r.router_weights[0] - r.router_weights[1]) <= 2 * tol.weights)
        if tick.phase is not None and tick.phase != r.phase and not tie:
            return self._diverge(report, tick, PHASE_TOPIC, "phase", tick.phase, r.phase)
        if ROUTER_TOPIC not in tick.unrecorded and (tick.weights is not None or r.router_weights is not None):
            if tick.weights is None or r.router_weights is None:
                return self._diverge(report, tick, ROUTER_TOPIC, "[p_seek, p_follow]",
                                     tick.weights, r.router_weights)
            for name, exp, got in zip(("p_seek", "p_follow"), tick.weights, r.router_weights):
                err = abs(exp - got)
                report.max_err["weights"] = max(report.max_err["weights"], err)
                if not err <= tol.weights:
                    return self._diverge(report, tick, ROUTER_TOPIC, name, exp, float(got))
        if tick.waypoints is not None:
            got = np.asarray(r.waypoints, dtype=float).reshape(-1, 3)
            if got.shape != tick.waypoints.shape:
                return self._diverge(report, tick, WAYPOINTS_TOPIC, "shape",
                                     tick.waypoints.shape, got.shape)
            err = np.concatenate([np.abs(got[:, :2] - tick.waypoints[:, :2]).ravel(),
                                  _angle_diff(got[:, 2], tick.waypoints[:, 2])])
            worst = int(np.argmax(err))
            report.max_err["waypoints"] = max(report.max_err["waypoints"], float(err[worst]))
            if not err[worst] <= tol.waypoints:
                i, j = (worst // 2, worst % 2) if worst < 2 * len(got) else (worst - 2 * len(got), 2)
                return self._diverge(report, tick, WAYPOINTS_TOPIC, f"waypoint {i} {'xyt'[j]}",
                                     float(tick.waypoints[i, j]), float(got[i, j]))
        return True


def check_bag(bag_path, checkpoint=None, tol: ToleranceConfig = ToleranceConfig(), device: str = "cpu",
              batch: int = DEFAULT_BATCH):
    """Open the bag and the checkpoint, run the check; returns the CheckReport.

    batch: model steps computed together (1 = PolicyRuntime.step per frame, the node's path).
    """
    from uesf_policy_node.runtime import PolicyRuntime
    bag = BagReader(bag_path)
    try:
        rt = PolicyRuntime.from_checkpoint(checkpoint, device=device)
        report = ReplayChecker(rt, tol, batch).run(bag)
        report.checkpoint = str(rt.checkpoint_dir)
        recorded = bag.custom_data.get("checkpoint_sha256", "")
        if recorded and rt.checkpoint_dir is not None:
            now = checkpoint_hash(rt.checkpoint_dir)
            if now != recorded:
                report.checkpoint_note = (
                    f"note: the bag was recorded with checkpoint sha256 {recorded[:12]}, this "
                    f"check uses {now[:12]} ({rt.checkpoint_dir}): differences are expected "
                    "after a model change; regenerate the bags (bags/README.md)")
        return report
    finally:
        bag.close()


def _keep_freed_memory() -> None:
    """glibc malloc: serve large blocks from the heap and keep freed memory (best effort).

    By default glibc maps each large block (the batched activations, ~1-6 MB) with
    mmap and unmaps it on free, so every batch pays fresh page faults; with these
    settings the check ran ~5% faster here (in-process A/B, 4 x 3 shipped bags each
    way, alternating: mean 10.2x vs 9.7x real time).  The process keeps its peak
    heap (tens of MB for the tiny preset) until it exits.  No-op off glibc.
    """
    try:
        import ctypes
        libc = ctypes.CDLL("libc.so.6")
        m_trim_threshold, m_top_pad, m_mmap_threshold = -1, -2, -3
        libc.mallopt(m_mmap_threshold, 256 << 20)
        libc.mallopt(m_trim_threshold, 1 << 30)
        libc.mallopt(m_top_pad, 64 << 20)
    except (OSError, AttributeError):
        pass


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="replay_check", description="Check that the policy still "
                                 "reproduces a recorded episode bag.")
    ap.add_argument("bag", nargs="+", help="episode bag directory (one or more)")
    ap.add_argument("--checkpoint", default=None, help="checkpoint directory (default: shipped)")
    ap.add_argument("--tolerance", type=float, default=DEFAULT_TOL,
                    help=f"absolute tolerance for commands and router weights (default {DEFAULT_TOL})")
    ap.add_argument("--waypoint-tolerance", type=float, default=None,
                    help="absolute tolerance for waypoints [m, rad] (default: --tolerance)")
    ap.add_argument("--device", default="cpu", help="cpu, cuda or auto")
    ap.add_argument("--batch", type=int, default=DEFAULT_BATCH,
                    help=f"model steps computed together: frames through the vision towers and "
                         f"windows through the backbone (default {DEFAULT_BATCH}; 1 = "
                         "PolicyRuntime.step per frame, the policy node's own path)")
    ap.add_argument("--threads", type=int, default=1,
                    help="torch CPU threads (1 = reproducible figures on a shared machine)")
    args = ap.parse_args(argv)
    try:
        tol = ToleranceConfig(args.tolerance, args.tolerance,
                              args.tolerance if args.waypoint_tolerance is None
                              else args.waypoint_tolerance)
    except ValueError as exc:
        print(f"replay_check: error: {exc}", file=sys.stderr)
        return 2
    if args.batch < 1:
        print(f"replay_check: error: --batch {args.batch}: give 1 or more", file=sys.stderr)
        return 2
    for bag in args.bag:           # bad paths fail fast, before torch is imported
        try:
            with BagReader(bag) as r:
                require_topics(r)
        except BagError as exc:
            print(f"replay_check: error: {exc}", file=sys.stderr)
            return 2
    _keep_freed_memory()
    import torch

    from uesf_policy_node.model.checkpoint import CheckpointError
    torch.set_num_threads(max(1, args.threads))
    worst = 0
    for bag in args.bag:
        try:
            report = check_bag(bag, args.checkpoint, tol, args.device, args.batch)
        except (BagError, CheckpointError) as exc:
            print(f"replay_check: error: {exc}", file=sys.stderr)
            return 2
        if report.checkpoint_note:
            print(report.checkpoint_note)
        if report.ok:
            print(f"replay_check: {bag}: OK: {report.summary(tol)}")
        else:
            print(f"replay_check: {bag}: MISMATCH: {report.divergence.line()}")
            print(f"replay_check: {bag}: checked so far: {report.summary(tol)}")
            worst = 1
    return worst


if __name__ == "__main__":
    sys.exit(main())
