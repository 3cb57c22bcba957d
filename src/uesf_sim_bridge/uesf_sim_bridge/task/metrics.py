"""UESF task metrics, exactly as ../shared/spec/task-and-metrics.md defines them.

Two layers:

* :class:`TrajectoryEvaluator` is pure: it takes per-step numbers (robot pose,
  target torso point, line-of-sight flag, distances to every person, contact
  flag) and keeps the episode state machine.  Unit tests feed it hand-built
  trajectories.
* :class:`EpisodeEvaluator` reads those numbers from a live ``World`` after
  each ``world.step`` and forwards them to a ``TrajectoryEvaluator``.

Step convention: ``update()`` is called after every control step, so update
number 1 is the state after the first action.  The seek budget counts updates
in the seek phase (at most ``SEEK_BUDGET`` of them).  The step at which
``found`` first holds for the target gets ``z_t = 1``; it is followed by
``FOLLOW_STEPS`` following steps, each scored for following-step success.
A collision at the found step itself happens with ``z_t = 1`` and counts as a
following-phase collision.

Plain numpy; no rclpy.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

# --- constants of the task (task-and-metrics.md; the paper, Sec. 4.5) -------
FOUND_DISTANCE_M = 1.7            # found(t): planar distance <= 1.7 m (and facing)
FACING_HALF_ANGLE_RAD = math.radians(30.0)  # facing(t): bearing within +-30 deg
FOLLOW_MIN_M = 1.0                # following-step success: 1.0 <= d <= 3.0 m ...
FOLLOW_MAX_M = 3.0                # ... and facing(t)
LOST_STEPS = 30                   # > 30 consecutive failed following steps = lost
COLLISION_DISTANCE_M = 0.5        # planar centre distance < 0.5 m = collision
SEEK_BUDGET = 500                 # S_max: seek steps (50 s at 10 Hz)
FOLLOW_STEPS = 200                # F: following steps after found (20 s)
WILSON_Z95 = 1.959963984540054    # two-sided 95% normal quantile for the Wilson interval

# Outcomes of one episode.
OUTCOME_SUCCESS = "success"
OUTCOME_NOT_FOUND = "not_found"       # seek budget spent
OUTCOME_LOST = "lost"                 # > LOST_STEPS failed following steps in a row
OUTCOME_COLLISION = "collision"       # person collision in the following phase
OUTCOME_FINAL_FAIL = "final_step_fail"  # F steps done but the last one was not a success
OUTCOME_RUNNING = "running"
OUTCOME_ABORTED = "aborted"           # stopped from outside before the episode ended


def wrap_angle(a: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def bearing(robot_pose: Sequence[float], point_xy: Sequence[float]) -> float:
    """Bearing [rad] of ``point_xy`` from the robot heading (ccw positive)."""
    x, y, yaw = float(robot_pose[0]), float(robot_pose[1]), float(robot_pose[2])
    return wrap_angle(math.atan2(float(point_xy[1]) - y, float(point_xy[0]) - x) - yaw)


def planar_distance(robot_pose: Sequence[float], point_xy: Sequence[float]) -> float:
    return math.hypot(float(point_xy[0]) - float(robot_pose[0]),
                      float(point_xy[1]) - float(robot_pose[1]))


def facing(robot_pose: Sequence[float], torso_xy: Sequence[float], line_of_sight: bool) -> bool:
    """facing(t): torso bearing within +-30 deg of the heading AND the camera ray unblocked."""
    return bool(line_of_sight) and abs(bearing(robot_pose, torso_xy)) <= FACING_HALF_ANGLE_RAD


def found(robot_pose: Sequence[float], torso_xy: Sequence[float], line_of_sight: bool) -> bool:
    """found(t): planar distance <= 1.7 m AND facing(t)."""
    return (planar_distance(robot_pose, torso_xy) <= FOUND_DISTANCE_M
            and facing(robot_pose, torso_xy, line_of_sight))


FAILURE_CAUSES = ("occluded", "off_cone", "too_near", "too_far")


def following_failure_cause(robot_pose: Sequence[float], torso_xy: Sequence[float],
                            line_of_sight: bool) -> str | None:
    """Why a following step fails, or None when it succeeds: the first that holds of
    occluded (no line of sight), off_cone (|bearing| > 30 deg), too_near (< 1.0 m),
    too_far (> 3.0 m): not facing(t) is the first two, outside the band the last two.
    ``following_success`` is this returning None, so the metric and its diagnosis are one rule."""
    if not line_of_sight:
        return "occluded"
    if abs(bearing(robot_pose, torso_xy)) > FACING_HALF_ANGLE_RAD:
        return "off_cone"
    d = planar_distance(robot_pose, torso_xy)
    if d < FOLLOW_MIN_M:
        return "too_near"
    if d > FOLLOW_MAX_M:
        return "too_far"
    return None


def following_success(robot_pose: Sequence[float], torso_xy: Sequence[float],
                      line_of_sight: bool) -> bool:
    """Following-step success: 1.0 m <= distance <= 3.0 m AND facing(t)."""
    return following_failure_cause(robot_pose, torso_xy, line_of_sight) is None


@dataclass(frozen=True)
class StepObservation:
    """The per-step numbers the metrics need.

    robot_pose: (x, y, yaw) [m, m, rad]; target_torso: (x, y[, z]) of the
    target's torso centre [m]; line_of_sight: camera -> target torso ray is not
    blocked by walls/furniture; person_distances: (N,) planar centre distance
    robot -> every person (target included) [m]; contact: the robot geometry
    touches some person this step (MuJoCo contact).
    """

    robot_pose: tuple[float, float, float]
    target_torso: tuple[float, ...]
    line_of_sight: bool
    person_distances: tuple[float, ...]
    contact: bool = False

    def __post_init__(self):
        if len(self.robot_pose) != 3:
            raise ValueError(f"robot_pose must be (x, y, yaw), got {self.robot_pose!r}")
        if len(self.target_torso) < 2:
            raise ValueError(f"target_torso must be (x, y) or (x, y, z), got {self.target_torso!r}")
        if not all(math.isfinite(float(v)) for v in (*self.robot_pose, *self.target_torso[:2])):
            raise ValueError("robot_pose and target_torso must be finite numbers")

    @property
    def collision(self) -> bool:
        """Collision: MuJoCo contact OR planar centre distance to any person < 0.5 m."""
        near = any(float(d) < COLLISION_DISTANCE_M for d in self.person_distances)
        return bool(self.contact) or near


@dataclass
class EpisodeLimitsConfig:
    """Episode lengths; the spec's values by default (change only for tests)."""

    seek_budget: int = SEEK_BUDGET
    follow_steps: int = FOLLOW_STEPS
    lost_steps: int = LOST_STEPS
    # Follow-only mode (task-and-metrics.md): the following phase counts from the first
    # step (found step = 0), with the same lost, collision and success rules.
    follow_only: bool = False

    def __post_init__(self):
        for name in ("seek_budget", "follow_steps", "lost_steps"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"EpisodeLimitsConfig.{name} must be >= 1, got {getattr(self, name)}")


# Deprecated alias of EpisodeLimitsConfig, kept for one release (configuration classes are *Config).
EpisodeLimits = EpisodeLimitsConfig


@dataclass
class TrajectoryEvaluator:
    """Pure per-episode state machine of the UESF metrics.

    ``geodesic`` maps (start_xy, target_xy) -> geodesic length [m] on the
    robot-radius-inflated grid; it is called once, at the found step, for the
    Search SPL reference length.  ``start_pose`` is the robot pose at step 0.
    """

    start_pose: tuple[float, float, float]
    geodesic: Callable[[tuple[float, float], tuple[float, float]], float]
    limits: EpisodeLimitsConfig = field(default_factory=EpisodeLimitsConfig)
    episode_id: str = ""

    def __post_init__(self):
        self.start_pose = tuple(float(v) for v in self.start_pose)
        if len(self.start_pose) != 3:
            raise ValueError(f"start_pose must be (x, y, yaw), got {self.start_pose!r}")
        self.stage = 0                   # z_t of the last update
        self.steps = 0                   # updates so far
        self.seek_steps = 0
        self.found_step: int | None = None   # update index (1-based) at which found first held
        self.follow_done = 0             # following steps scored so far
        self.follow_successes = 0
        self.fail_run = 0                # consecutive failed following steps
        self.seek_collision_steps = 0
        self.seek_collision_events = 0   # onsets of a seek collision
        self.follow_collision = False
        self.path_length = 0.0           # robot planar path length so far [m]
        self.path_to_found = 0.0         # p_i
        self.geodesic_to_found = 0.0     # l_i (minus 1.7, floored at 0)
        self.last_follow_success = False
        self.outcome = OUTCOME_RUNNING
        self._last_xy = self.start_pose[:2]
        self._was_colliding = False
        if self.limits.follow_only:       # found at step 0: l_i = p_i = 0, so SPL term 1
            self.stage = 1
            self.found_step = 0

    @property
    def done(self) -> bool:
        return self.outcome != OUTCOME_RUNNING

    def update(self, obs: StepObservation) -> bool:
        """Score the state after one control step. Returns done."""
        if self.done:
            raise RuntimeError(f"episode {self.episode_id!r} already ended ({self.outcome}); "
                               "start a new evaluator for the next episode")
        self.steps += 1
        self._advance_path(obs.robot_pose)
        if self.stage == 0:
            self._seek_update(obs)
        else:
            self._follow_update(obs)
        return self.done

    def _advance_path(self, pose) -> None:
        x, y = float(pose[0]), float(pose[1])
        self.path_length += math.hypot(x - self._last_xy[0], y - self._last_xy[1])
        self._last_xy = (x, y)

    def _seek_update(self, obs: StepObservation) -> None:
        self.seek_steps += 1
        if found(obs.robot_pose, obs.target_torso, obs.line_of_sight):
            self._enter_follow(obs)
            return
        colliding = obs.collision
        if colliding:
            self.seek_collision_steps += 1
            if not self._was_colliding:
                self.seek_collision_events += 1
        self._was_colliding = colliding
        if self.seek_steps >= self.limits.seek_budget:
            self.outcome = OUTCOME_NOT_FOUND

    def _enter_follow(self, obs: StepObservation) -> None:
        self.stage = 1
        self.found_step = self.steps
        self.path_to_found = self.path_length
        target_xy = (float(obs.target_torso[0]), float(obs.target_torso[1]))
        geo = float(self.geodesic(self.start_pose[:2], target_xy))
        if not math.isfinite(geo):
            # The robot reached the target, so a path exists; an unreachable
            # cell on the inflated grid (target hugging a wall) falls back to
            # the straight line, the shortest any path can be.
            geo = math.dist(self.start_pose[:2], target_xy)
        self.geodesic_to_found = max(0.0, geo - FOUND_DISTANCE_M)
        if obs.collision:
            self._end_collision()

    def _follow_update(self, obs: StepObservation) -> None:
        if obs.collision:
            self._end_collision()
            return
        ok = following_success(obs.robot_pose, obs.target_torso, obs.line_of_sight)
        self.follow_done += 1
        self.last_follow_success = ok
        if ok:
            self.follow_successes += 1
            self.fail_run = 0
        else:
            self.fail_run += 1
        if self.fail_run > self.limits.lost_steps:
            self.outcome = OUTCOME_LOST
        elif self.follow_done >= self.limits.follow_steps:
            self.outcome = OUTCOME_SUCCESS if ok else OUTCOME_FINAL_FAIL

    def _end_collision(self) -> None:
        self.follow_collision = True
        self.outcome = OUTCOME_COLLISION

    def abort(self) -> None:
        """Mark a running episode as stopped from outside (counts as a failure)."""
        if not self.done:
            self.outcome = OUTCOME_ABORTED

    def spl_term(self) -> float:
        """S_i * l_i / max(p_i, l_i); 1.0 when found with l_i = p_i = 0."""
        if self.found_step is None:
            return 0.0
        denom = max(self.path_to_found, self.geodesic_to_found)
        return 1.0 if denom <= 0.0 else self.geodesic_to_found / denom

    def result(self) -> dict:
        """Per-episode metrics (JSON-serialisable)."""
        return {
            "episode_id": self.episode_id,
            "outcome": self.outcome,
            "success": self.outcome == OUTCOME_SUCCESS,
            "found": self.found_step is not None,
            "found_step": self.found_step,
            "steps": self.steps,
            "follow_steps_planned": self.limits.follow_steps,
            "follow_steps_done": self.follow_done,
            "follow_successes": self.follow_successes,
            "follow_collision": self.follow_collision,
            "seek_collision_steps": self.seek_collision_steps,
            "seek_collision_events": self.seek_collision_events,
            "path_length": round(self.path_length, 4),
            "path_to_found": round(self.path_to_found, 4),
            "geodesic_to_found": round(self.geodesic_to_found, 4),
            "spl": self.spl_term(),
        }


def wilson_interval(successes: int, n: int, z: float = WILSON_Z95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion; (0, 1) when n == 0."""
    if n <= 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def aggregate(results: Sequence[dict]) -> dict:
    """Benchmark figures over per-episode results (``TrajectoryEvaluator.result()``).

    tsr: successes / episodes.  cr: episodes with a following-phase person
    collision / episodes.  seek_collisions: episodes with at least one
    seek-phase collision / episodes (reported apart from CR, as the spec asks).
    fr: successful following steps / (F * episodes that reached the following
    phase).  spl: mean over ALL episodes of S_i l_i / max(p_i, l_i).
    """
    results = list(results)
    n = len(results)
    if n == 0:
        raise ValueError("aggregate() needs at least one episode result")
    successes = sum(1 for r in results if r["success"])
    reached = [r for r in results if r["found"]]
    planned = sum(int(r["follow_steps_planned"]) for r in reached)
    follow_ok = sum(int(r["follow_successes"]) for r in reached)
    lo, hi = wilson_interval(successes, n)
    return {
        "episodes": n,
        "tsr": successes / n,
        "tsr_ci95": [lo, hi],
        "cr": sum(1 for r in results if r["follow_collision"]) / n,
        "seek_collisions": sum(1 for r in results if r["seek_collision_steps"] > 0) / n,
        "seek_collision_steps_mean": float(np.mean([r["seek_collision_steps"] for r in results])),
        "fr": follow_ok / planned if planned else 0.0,
        "spl": float(np.mean([r["spl"] for r in results])),
        "found_rate": len(reached) / n,
        "reached_follow": len(reached),
        "outcomes": {k: sum(1 for r in results if r["outcome"] == k)
                     for k in sorted({r["outcome"] for r in results})},
    }


def table_header() -> str:
    return "| setting | method | TSR | CR | FR | SPL |\n| --- | --- | --- | --- | --- | --- |"


def format_row(setting: str, method: str, agg: dict) -> str:
    """One row in the paper's table format: | single | name | TSR | CR | FR | SPL |."""
    return (f"| {setting} | {method} | {agg['tsr']:.2f} | {agg['cr']:.2f} | "
            f"{agg['fr']:.2f} | {agg['spl']:.2f} |")


# --- the live-world adapter ---------------------------------------------------
ROBOT_RADIUS_M = 0.25   # inflation radius of the SPL geodesic grid (the robot base radius)
GRID_RESOLUTION_M = 0.1  # SPL geodesic grid cell [m]


def observe(world) -> StepObservation:
    """Read one StepObservation from a World (uesf_sim_bridge.world.world API)."""
    pose = tuple(float(v) for v in world.robot_pose())
    torsos = np.asarray(world.torso_points(), dtype=float)     # (N, 3)
    cam_pose = world.camera_pose()                              # (position (3,), rotation (3, 3))
    cam = np.asarray(cam_pose[0] if isinstance(cam_pose, tuple) else cam_pose, dtype=float).reshape(-1)[:3]
    los = bool(world.line_of_sight(cam, torsos[0]))
    people = np.asarray(world.people_poses(), dtype=float)      # (N, 3)
    dists = np.hypot(people[:, 0] - pose[0], people[:, 1] - pose[1])
    return StepObservation(robot_pose=pose, target_torso=tuple(torsos[0]), line_of_sight=los,
                           person_distances=tuple(float(d) for d in dists),
                           contact=bool(world.person_contacts()))


class EpisodeEvaluator:
    """Metrics of one episode on a live World; call ``update()`` after each step."""

    def __init__(self, spec, world, limits: EpisodeLimitsConfig | None = None, grid=None):
        self.spec = spec
        self.world = world
        self._grid = grid
        self.evaluator = TrajectoryEvaluator(
            start_pose=tuple(world.robot_pose()), geodesic=self._geodesic,
            limits=limits or EpisodeLimitsConfig(), episode_id=getattr(spec, "episode_id", ""))
        self.last_observation: StepObservation | None = None   # set by update()

    def _geodesic(self, a, b) -> float:
        if self._grid is None:
            apt = getattr(self.world, "apartment", None) or getattr(self.world, "apt")
            self._grid = apt.occupancy(resolution=GRID_RESOLUTION_M, inflate=ROBOT_RADIUS_M)
        return float(self._grid.geodesic_distance(a, b))

    @property
    def stage(self) -> int:
        return self.evaluator.stage

    @property
    def done(self) -> bool:
        return self.evaluator.done

    def update(self) -> bool:
        self.last_observation = observe(self.world)     # the state just scored (hooks read it)
        return self.evaluator.update(self.last_observation)

    def result(self) -> dict:
        out = self.evaluator.result()
        for key in ("split", "setting"):
            if hasattr(self.spec, key):
                out[key] = getattr(self.spec, key)
        return out
