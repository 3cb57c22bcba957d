"""The data teacher: a seek-and-follow controller that a camera policy can imitate.

The privileged ``Expert`` drives the shortest path to the target from the first
step, while the target is hidden: behaviour cloning of that learns the mean
motion over every place the target could be (the imitation gap).  The teacher's
seek actions depend only on what the robot has observed and on the instruction
(task-and-metrics.md, "Expert, teacher and samples"):

* Before the target has been in the camera's view, it explores the home the way
  a person who knows the house looks for someone: it first looks around where
  it stands, then visits the room kind the instruction names (nearest first),
  then every other room, nearest next, turning on the spot in each to sweep it.
  It uses the map (the house is known) but never the target's position.
* "In view" = the target's torso centre inside the camera's horizontal field of
  view (+-45 deg), a ray from the camera to it unblocked by walls and furniture,
  and at most ``see_range`` (6 m: at 128 px a person there is still ~20 px tall).
* Once seen, it approaches the target while it stays in view, and drives to the
  last position where it saw it when it drops out of view; there it sweeps, and
  with no sight of it resumes the tour.
* From the found step on (found(t) of the spec), it follows exactly as the
  Expert does (the follow planner), whose commands keep the target in the
  camera's cone and at ~1.7-2 m: what the frames show.

The Expert's people-safety filter (``_safe_command``) stays on in both phases
(``TeacherConfig.safety = "filter"``; "yield" replaces it with a rule that only
slows for the people the camera shows, ``ReactiveServoTeacher``).

    teacher = Teacher(world, spec, follow_steps=limits.follow_steps)
    v, omega = teacher.act()         # before each world.step
    teacher.stage, teacher.seen      # z_t, and whether the target has been in view

Plain Python + numpy; no rclpy.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..task.metrics import FOLLOW_STEPS, bearing, observe
from ..world import robot as robot_mod
from .expert import OMEGA_MAX, V_MAX, V_MIN, Expert, ExpertConfig

HALF_HFOV_RAD = math.radians(robot_mod.HFOV_DEG / 2.0)
UNSEEN_FAR_M = 1e6   # where the safety filter places a target that has not been seen yet
REGAIN_MODES = ("last-seen", "viewpoint", "camera")
# what the people-safety filter assumes people will do: "exact" (the Expert's: their routes, pauses
# and turns, which no frame shows) or "constant-velocity" (each walks on as it walked the last step)
FORECAST_MODES = ("exact", "constant-velocity")
# how the teacher keeps clear of people: "filter" (the Expert's people-safety filter: candidate commands
# scored against the forecast) or "yield" (only people the camera shows, each walking on the way it walks
# now; the fastest speed at the nominal steering that keeps them all reactive_radius away: ReactiveServoTeacher)
SAFETY_MODES = ("filter", "yield")
# regain "camera": the last sighting is carried on at the target's last seen walking velocity for at
# most this long (a person keeps walking for a second or two where they were going)
CAMERA_EXTRAPOLATE_S = 1.5


@dataclass
class TeacherConfig:
    """Exploration constants (metres, seconds, radians)."""

    see_range: float = 6.0            # m: the target counts as seen within this planar distance
    sweep_omega: float = 1.8          # rad/s while sweeping a room on the spot
    sweep_angle: float = 1.5 * math.pi  # rad turned per sweep (the arrival view covers the rest)
    arrive_radius: float = 0.6        # m: a room goal (or the last seen point) is reached within this
    goal_snap: float = 1.5            # m: a room goal is the free cell nearest its centre within this
    stuck_steps: int = 60             # steps without 0.3 m progress towards a goal: skip the goal
    # ServoTeacher, target out of view while following: "last-seen" drives the path to where the
    # camera last showed it (what the frames explain), "viewpoint" the Expert's way (the nearest
    # place that sees its current position past the walls), "camera" never reads the target's position
    # out of view: the path to the last sighting carried on at its last seen velocity, then a turn on
    # the spot towards where it was walking (CameraServoTeacher's docstring)
    regain: str = "last-seen"
    # m: this close to the point "last-seen" hands over to "viewpoint", and "camera" turns on the spot
    regain_arrive: float = 0.4
    forecast: str = "exact"           # FORECAST_MODES: the people-safety filter's forecast
    safety: str = "filter"            # SAFETY_MODES
    reactive_radius: float = 0.8      # m: safety "yield" keeps every person it sees at least this far
    reactive_horizon: float = 2.0     # s: over which safety "yield" checks that distance
    reactive_speeds: int = 16         # speeds tried from the nominal one down to V_MIN
    # with no safe speed at the nominal steering: also every (v, omega) of the Expert's candidate grid,
    # the one nearest the nominal command among the safe ones (or the safest), e.g. turning away
    # (first 50 follow-only test episodes: CR 0.34 with it, 0.20 without)
    reactive_turn: bool = False

    def __post_init__(self):
        if not 0.5 <= self.see_range <= 12.0:
            raise ValueError(f"see_range {self.see_range} m outside [0.5, 12]: the camera resolves people "
                             "only within a few metres")
        if not 0.0 < self.sweep_omega <= OMEGA_MAX:
            raise ValueError(f"sweep_omega must be in (0, {OMEGA_MAX}] rad/s (the spec's limit)")
        if not 0.0 <= self.sweep_angle <= 2 * math.pi:
            raise ValueError("sweep_angle must be in [0, 2 pi] rad")
        if self.arrive_radius <= 0 or self.goal_snap <= 0 or self.stuck_steps < 1:
            raise ValueError("arrive_radius and goal_snap must be > 0 m and stuck_steps >= 1")
        if self.regain not in REGAIN_MODES:
            raise ValueError(f"regain {self.regain!r}: use one of {REGAIN_MODES}")
        if self.regain_arrive <= 0:
            raise ValueError("regain_arrive must be > 0 m")
        if self.forecast not in FORECAST_MODES:
            raise ValueError(f"forecast {self.forecast!r}: use one of {FORECAST_MODES}")
        if self.safety not in SAFETY_MODES:
            raise ValueError(f"safety {self.safety!r}: use one of {SAFETY_MODES}")
        if not 0.5 < self.reactive_radius <= 3.0:
            raise ValueError(f"reactive_radius {self.reactive_radius} m: use (0.5, 3] (above the collision distance)")
        if not 0.0 < self.reactive_horizon <= 10.0 or self.reactive_speeds < 2:
            raise ValueError("reactive_horizon must be in (0, 10] s and reactive_speeds >= 2")


def in_camera_view(world, pose, torso, line_of_sight: bool, see_range: float) -> bool:
    """The target's torso centre inside the HFOV, unblocked, and within ``see_range`` m."""
    cam = world.camera_pose()[0]
    cam_pose = (float(cam[0]), float(cam[1]), float(pose[2]))
    d = math.hypot(float(torso[0]) - cam_pose[0], float(torso[1]) - cam_pose[1])
    return bool(line_of_sight) and d <= see_range and abs(bearing(cam_pose, torso[:2])) <= HALF_HFOV_RAD


class Teacher(Expert):
    """The learnable data teacher (module doc).  Follow phase = the Expert's."""

    def __init__(self, world, spec=None, config: ExpertConfig | None = None, follow_steps: int = FOLLOW_STEPS,
                 found_at: int | None = None, teacher_config: TeacherConfig | None = None):
        super().__init__(world, spec, config, follow_steps=follow_steps, found_at=found_at)
        self.tcfg = teacher_config or TeacherConfig()
        self.seen = found_at is not None       # the target has been in the camera's view
        self.last_seen: tuple[float, float] | None = None
        self._seen_velocity = (0.0, 0.0)       # the target's velocity between its last two sightings
        self._unseen_steps = 0                 # steps since the last sighting
        self.visible = False                   # in view at the last act()
        self._tour: list[tuple[float, float]] = []
        self._tour_built = False
        self._sweep_left = 0.0                 # rad still to turn in the current sweep
        self._goal_best = math.inf             # closest path length to the current goal so far
        self._goal_since = 0                   # steps since that improved by 0.3 m
        self._start_sweep(self.tcfg.sweep_angle)   # look around first

    # ------------------------------------------------------------------ tour
    def _room_goal(self, room) -> tuple[float, float] | None:
        cx, cy = room.center
        cell = self.grid.nearest_free_cell(cx, cy, radius=self.tcfg.goal_snap)
        if cell is None:
            return None
        x, y = self.grid.cell_to_world(*cell)
        return (x, y) if room.contains(x, y) else None

    def _build_tour(self, pose) -> None:
        """Room goals: the named room kind first (nearest first), then the others nearest-next."""
        apt = self.world.apartment
        named = getattr(self.spec, "target_room", None)
        here = apt.room_at(pose[0], pose[1])
        goals = []
        for room in apt.rooms:
            goal = self._room_goal(room)
            if goal is not None:
                goals.append((room.kind == named, room is here, goal))
        tour: list[tuple[float, float]] = []
        at = (pose[0], pose[1])
        for first in (True, False):
            pool = [g for f, h, g in goals if f == first and not (h and not first)]
            while pool:
                field = self.grid.distance_field(at)
                dist = [self._field_at(field, g) for g in pool]
                k = int(np.argmin(dist))
                at = pool.pop(k)
                tour.append(at)
        self._tour = tour
        self._tour_built = True

    def _field_at(self, field: np.ndarray, xy) -> float:
        r, c = self.grid.world_to_cell(float(xy[0]), float(xy[1]))
        if not self.grid.in_bounds(r, c):
            return math.inf
        return float(field[r, c])

    def _start_sweep(self, angle: float) -> None:
        self._sweep_left = float(angle)

    def _next_goal(self, pose) -> tuple[float, float] | None:
        if not self._tour_built or not self._tour:
            self._build_tour(pose)          # a finished tour starts again from here
            self._goal_best, self._goal_since = math.inf, 0
        return self._tour[0] if self._tour else None

    def _reach(self, pose, goal) -> tuple[float, float] | None:
        """Pursuit towards ``goal``; None once it is reached (or unreachable for too long)."""
        path = self._path(pose, goal)
        left = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) if len(path) > 1 else 0.0
        if left <= self.tcfg.arrive_radius:
            return None
        if left < self._goal_best - 0.3:
            self._goal_best, self._goal_since = left, 0
        else:
            self._goal_since += 1
            if self._goal_since > self.tcfg.stuck_steps:
                return None
        return self._pursuit(pose, path)

    def _explore(self, pose) -> tuple[float, float]:
        if self._sweep_left > 0.0:
            self._sweep_left -= self.tcfg.sweep_omega * self.world.dt
            return 0.0, self.tcfg.sweep_omega
        if self.last_seen is not None:      # drive to where the target was last seen
            cmd = self._reach(pose, self.last_seen)
            if cmd is not None:
                return cmd
            self.last_seen = None           # there, and not in view: look around, then tour on
            self._goal_best, self._goal_since = math.inf, 0
            self._start_sweep(2 * math.pi)
            return self._explore(pose)
        goal = self._next_goal(pose)
        if goal is None:                    # no reachable room: sweep where we are
            self._start_sweep(self.tcfg.sweep_angle)
            return self._explore(pose)
        cmd = self._reach(pose, goal)
        if cmd is not None:
            return cmd
        self._tour.pop(0)                   # arrived: sweep this room
        self._goal_best, self._goal_since = math.inf, 0
        self._start_sweep(self.tcfg.sweep_angle)
        return self._explore(pose)

    def _predict_people(self, steps: int) -> np.ndarray:
        """The safety filter's people forecast (the Expert's, or at constant velocity: TeacherConfig.forecast),
        without the target until it has been seen: its position is not known before (it is treated as far away)."""
        future = self._constant_velocity_forecast(steps) if self.tcfg.forecast == "constant-velocity" \
            else super()._predict_people(steps)
        if not self.seen:
            future = future.copy()
            future[:, 0] = UNSEEN_FAR_M
        return future

    def _safe_command(self, pose, v0: float, omega0: float, visible: bool) -> tuple[float, float]:
        """TeacherConfig.safety: the Expert's people-safety filter, or the camera's "yield" rule."""
        if self.tcfg.safety == "yield":
            return self._yield_command(pose, v0, omega0)
        return super()._safe_command(pose, v0, omega0, visible)

    def _seen_people(self, pose) -> np.ndarray:
        """Indices of the people the camera shows now (torso inside the HFOV, within see_range, unblocked)."""
        torsos = np.asarray(self.world.torso_points(), dtype=float)                 # (N, 3)
        cam = np.asarray(self.world.camera_pose()[0], dtype=float).reshape(-1)[:3]
        # the cone and range first (in_camera_view, the target's test), the ray cast only inside them
        return np.array([i for i, t in enumerate(torsos)
                         if in_camera_view(self.world, pose, t, True, self.tcfg.see_range)
                         and self.world.line_of_sight(cam, t)], dtype=int)

    @staticmethod
    def _nearest_approach(traj: np.ndarray, future: np.ndarray) -> np.ndarray:
        """(C,) the least distance of each rollout (C, T, 2) to any forecast person (T, N, 2)."""
        return np.linalg.norm(traj[:, :, None, :] - future[None], axis=-1).min(axis=(1, 2))

    def _yield_command(self, pose, v0: float, omega0: float) -> tuple[float, float]:
        """Safety "yield": keep the nominal steering and take the fastest speed from v0 down to V_MIN
        whose straight rollout keeps every person the camera shows reactive_radius away over
        reactive_horizon, each person walking on as it walked the last step (what its facing and
        two frames show); with none, the speed that keeps them farthest.  People out of the camera's
        view are not looked at."""
        cfg = self.tcfg
        steps = max(1, int(round(cfg.reactive_horizon / self.world.dt)))
        future = self._constant_velocity_forecast(steps)   # every step, so its velocities are one step old
        seen = self._seen_people(pose)
        if not len(seen):
            return v0, omega0
        vs = np.linspace(v0, V_MIN, cfg.reactive_speeds) if v0 > V_MIN else np.array([v0])
        cands = np.stack([vs, np.full_like(vs, omega0), vs], axis=1)
        traj, _ = self._rollout(pose, cands, steps, switch=steps)                 # (C, T, 2)
        dmin = self._nearest_approach(traj, future[:, seen])
        safe = np.flatnonzero(dmin >= cfg.reactive_radius)
        if len(safe) or not cfg.reactive_turn:
            k = int(safe[0]) if len(safe) else int(np.argmax(dmin))
            return float(vs[k]), float(omega0)
        grid = self._candidates(v0, omega0)
        traj, _ = self._rollout(pose, grid, steps, switch=steps)
        dmin = self._nearest_approach(traj, future[:, seen])
        walls = self._wall_steps(traj[:, :max(1, int(round(self.cfg.wall_horizon / self.world.dt)))])
        dev = ((grid[:, 0] - v0) / (V_MAX - V_MIN)) ** 2 + ((grid[:, 1] - omega0) / (2 * OMEGA_MAX)) ** 2
        safe = np.flatnonzero((dmin >= cfg.reactive_radius) & (walls == 0))
        k = int(safe[np.argmin(dev[safe])]) if len(safe) else int(np.argmax(dmin - 10.0 * (walls > 0)))
        return float(grid[k, 0]), float(grid[k, 1])

    # ------------------------------------------------------------------ API
    def act(self) -> tuple[float, float]:
        """(v, omega) for the next control step, within the spec's limits."""
        pose = tuple(float(x) for x in self.world.robot_pose())
        self._update_stage(pose)
        obs = observe(self.world)
        self.visible = in_camera_view(self.world, pose, obs.target_torso, obs.line_of_sight, self.tcfg.see_range)
        if self.stage == 1:
            self.seen = True
            return super().act()
        target_pose = np.asarray(self.world.people_poses(), dtype=float)[0]
        self._target_speed(target_pose, pose)   # keeps the follow phase's speed estimate current
        if self.visible:
            self.seen = True
            self._sweep_left = 0.0
            self.last_seen = (float(obs.target_torso[0]), float(obs.target_torso[1]))
            self._goal_best, self._goal_since = math.inf, 0
            v, omega = self._seek(pose, self.last_seen, True)
        else:
            v, omega = self._explore(pose)
        v, omega = float(np.clip(v, V_MIN, V_MAX)), float(np.clip(omega, -OMEGA_MAX, OMEGA_MAX))
        v, omega = self._safe_command(pose, v, omega, self.visible)
        return float(np.clip(v, V_MIN, V_MAX)), float(np.clip(omega, -OMEGA_MAX, OMEGA_MAX))


class ServoTeacher(Teacher):
    """The teacher with a visual-servo follower instead of the follow planner.

    Seek as ``Teacher``.  From the found step on, while the target is in view
    (``in_camera_view``) every command is explained by the camera: face the target and
    hold the Expert's follow distance, with the target's speed away from the robot as
    feed-forward (what the change of its apparent size shows), like the ground-truth box
    servo of the EVT-Bench reference agent.  No forecast of where people will walk, no
    planner.  When the target is out of view (no line of sight: a wall or a door frame
    between them) it drives the shortest path to where the camera last showed it
    (``TeacherConfig.regain = "last-seen"``, what the history frames explain), and from
    ``regain_arrive`` of that point on it regains it as the Expert does (the nearest place
    that sees its current position past the walls, which the spec allows once the target
    has been seen).  ``regain = "viewpoint"`` does the latter from the first occluded
    step: first 100 follow-only test episodes, TSR 0.56 that way.  The people-safety filter
    stays on, but only against collisions: its tracking mode (candidate commands scored
    for keeping the target in the camera cone and in the distance band, from a forecast
    of where the target will walk) is off.  Measured on 4 val follow-only episodes, that
    mode replaced 15 % of the commands and cut the correlation of omega with the
    target's bearing from 0.95 to 0.14; without it the filter changes 1.7 % of them and
    the correlation is 0.85 (first 20 test episodes: TSR 0.70 -> 0.65, CR 0.00 both).
    Ignoring the target in the filter altogether gave CR 0.25.
    """

    def act(self) -> tuple[float, float]:
        pose = tuple(float(x) for x in self.world.robot_pose())
        self._update_stage(pose)
        if self.stage == 0:
            return super().act()     # the tour (found(t) does not hold at this state)
        obs = observe(self.world)
        self.visible = in_camera_view(self.world, pose, obs.target_torso, obs.line_of_sight, self.tcfg.see_range)
        self.seen = True
        target_pose = np.asarray(self.world.people_poses(), dtype=float)[0]
        speed = self._target_speed(target_pose, pose)
        if self.visible:
            seen_now = (float(obs.target_torso[0]), float(obs.target_torso[1]))
            if self.last_seen is not None and self._unseen_steps == 0:   # two sightings in a row
                self._seen_velocity = ((seen_now[0] - self.last_seen[0]) / self.world.dt,
                                       (seen_now[1] - self.last_seen[1]) / self.world.dt)
            self.last_seen, self._unseen_steps = seen_now, 0
        else:
            self._unseen_steps += 1
        if self.tcfg.regain == "camera" and not self.visible and self.last_seen is not None:
            v, omega = self._camera_regain(pose)
        elif (not obs.line_of_sight and self.tcfg.regain == "last-seen" and self.last_seen is not None
                and math.dist(pose[:2], self.last_seen) >= self.tcfg.regain_arrive):
            v, omega = self._pursuit(pose, self._path(pose, self.last_seen))
        else:
            v, omega = self._follow(pose, target_pose, obs.line_of_sight, speed)
        v, omega = float(np.clip(v, V_MIN, V_MAX)), float(np.clip(omega, -OMEGA_MAX, OMEGA_MAX))
        v, omega = self._safe_command(pose, v, omega, False)   # no target-tracking candidates
        return float(np.clip(v, V_MIN, V_MAX)), float(np.clip(omega, -OMEGA_MAX, OMEGA_MAX))

    def _camera_regain(self, pose) -> tuple[float, float]:
        """regain "camera": out of view, what the frames so far explain (no target position): the
        map path to the last sighting carried on at the last seen velocity (at most
        CAMERA_EXTRAPOLATE_S), and once there a turn on the spot towards the side it was walking to."""
        vx, vy = self._seen_velocity
        ahead = min(self._unseen_steps * self.world.dt, CAMERA_EXTRAPOLATE_S)
        goal = (self.last_seen[0] + vx * ahead, self.last_seen[1] + vy * ahead)
        if not self.grid.is_free(*goal):
            goal = self.last_seen
        if math.dist(pose[:2], goal) >= self.tcfg.regain_arrive:
            return self._pursuit(pose, self._path(pose, goal))
        heading = bearing(pose, (goal[0] + vx, goal[1] + vy)) if math.hypot(vx, vy) > 0.1 else \
            bearing(pose, self.last_seen)
        return 0.0, math.copysign(self.tcfg.sweep_omega, heading)


# The distance servo's follow law: v = gain * (d - distance), no feed-forward of the target's speed.
# A target walking at 1.1 m/s (the fastest) is followed at 1.6 + 1.1 / 1.5 = 2.33 m, a still one at
# 1.6 m: inside the success band [1, 3] m.
DISTANCE_SERVO_GAIN = 1.5
DISTANCE_SERVO_DISTANCE_M = 1.6


def distance_servo_config() -> ExpertConfig:
    return ExpertConfig(speed_feedforward=0.0, follow_gain=DISTANCE_SERVO_GAIN,
                        follow_distance=DISTANCE_SERVO_DISTANCE_M, regain_distance=DISTANCE_SERVO_DISTANCE_M)


class DistanceServoTeacher(ServoTeacher):
    """ServoTeacher whose speed is a function of the target's distance alone.

    The servo's feed-forward of the target's speed away from the robot is what its speed
    mostly is (on the g11 follow-only data, R^2 of the label v against that speed 0.59,
    against the distance 0.07), and one camera frame does not show it: a student reads
    it off its own past speed in the history (the copycat trap of model.md), which in
    closed loop repeats its own error.  Here v = DISTANCE_SERVO_GAIN * (d -
    DISTANCE_SERVO_DISTANCE_M), what the current frame shows (the towers' distance
    estimate), and a higher gain keeps a walking target inside the band."""

    def __init__(self, world, spec=None, config: ExpertConfig | None = None, follow_steps: int = FOLLOW_STEPS,
                 found_at: int | None = None, teacher_config: TeacherConfig | None = None):
        super().__init__(world, spec, config or distance_servo_config(), follow_steps=follow_steps,
                         found_at=found_at, teacher_config=teacher_config)


class CameraServoTeacher(DistanceServoTeacher):
    """DistanceServoTeacher whose regain never reads the target's position out of view
    (``TeacherConfig(regain="camera")``).

    Its parent regains as the Expert does once it reaches the last sighting: the nearest place
    that sees the target's current position, which no frame explains.  Here every command out of
    view follows from the frames so far: the map path to the last sighting carried on at the
    target's last seen velocity, then a turn on the spot towards where it was walking.  First 100
    follow-only test episodes: TSR 0.55 (the parent 0.66).  In a student's states its out-of-view
    labels still turn hard (round 1 on data/g13d1-q19: label |omega| 1.24 rad/s against 0.33
    driven; the parent's 1.35 against 0.31), so the privileged regain was not what made those
    labels hard (docs/reports/2026-12-21-memory-head-camera-regain.md)."""

    def __init__(self, world, spec=None, config: ExpertConfig | None = None, follow_steps: int = FOLLOW_STEPS,
                 found_at: int | None = None, teacher_config: TeacherConfig | None = None):
        super().__init__(world, spec, config, follow_steps=follow_steps, found_at=found_at,
                         teacher_config=teacher_config or TeacherConfig(regain="camera"))


class ForecastServoTeacher(CameraServoTeacher):
    """CameraServoTeacher whose people-safety filter forecasts every person at constant velocity
    (``TeacherConfig(regain="camera", forecast="constant-velocity")``) instead of the Expert's
    exact routes.  With the exact forecast the filter holds the robot still when the target is
    about to turn back or pause, which no frame shows: teacher-servo-c commands v < 0.2 m/s on 54 %
    of its facing steps at 2.6-3.0 m, where its law asks for 1.2 (2026-12-21 perception report)."""

    def __init__(self, world, spec=None, config: ExpertConfig | None = None, follow_steps: int = FOLLOW_STEPS,
                 found_at: int | None = None, teacher_config: TeacherConfig | None = None):
        super().__init__(world, spec, config, follow_steps=follow_steps, found_at=found_at,
                         teacher_config=teacher_config or TeacherConfig(regain="camera", forecast="constant-velocity"))


# teacher-servo-h's look-ahead of the people-safety filter [s] (the Expert's is 2.5 s)
SHORT_HORIZON_S = 1.5


class ShortHorizonServoTeacher(CameraServoTeacher):
    """CameraServoTeacher whose people-safety filter looks SHORT_HORIZON_S ahead instead of the
    Expert's 2.5 s (``ExpertConfig.horizon``): it still scores commands against where people will
    walk, but only 1.5 s ahead, where what the frames show (a person turning, stopping, coming
    back) mostly tells it.  With 2.5 s the filter holds the robot still seconds before the target
    turns back, which no frame explains (teacher-servo-c: v < 0.2 m/s on 54 % of its facing steps at
    2.6-3.0 m).  First 50 follow-only test episodes: TSR 0.58, CR 0.00, in-view slope of v on the
    distance 1.04 (correlation 0.91), against teacher-servo-c's 0.56, 0.00, 0.81 (0.74); with a
    1.0 s look-ahead 0.60, CR 0.04, 1.05 (0.92).  First 100: TSR 0.59 [0.49, 0.68], CR 0.01, FR 0.72
    (teacher-servo-c 0.55, 0.01, 0.68).  The data of runs/q26 (2026-12-21 teacher-horizon report)."""

    def __init__(self, world, spec=None, config: ExpertConfig | None = None, follow_steps: int = FOLLOW_STEPS,
                 found_at: int | None = None, teacher_config: TeacherConfig | None = None):
        super().__init__(world, spec, config or dataclasses.replace(distance_servo_config(), horizon=SHORT_HORIZON_S),
                         follow_steps=follow_steps, found_at=found_at, teacher_config=teacher_config)


class BrakingServoTeacher(ShortHorizonServoTeacher):
    """teacher-servo-h whose people-safety filter may only brake: its candidate commands are
    those no faster than the servo's own command (or than standing still, when the servo backs
    off).  It slows, stops, backs off and turns, but never speeds up past a person.

    Why: with the target closer than 0.65 m, teacher-servo-h drives forward in 11 % of its own
    states (g15) and in 31 % of the states its students lead it into (data/g15d1-q26; 1.2 m/s
    with a hard turn: a dodge past her that its exact forecast of her route makes safe).  The
    students copy the burst without the forecast: 8 of runs/q27's 11 collisions in the first 50
    follow-only test episodes come at 0.5-0.6 m right after the command flips from backing off
    (-0.2 m/s) to forward (+0.2 to +0.9 m/s).  First 50 follow-only test episodes: TSR 0.58,
    CR 0.04, FR 0.72 (teacher-servo-h 0.58, 0.00); 2026-12-21 braking-teacher report."""

    def _candidates(self, v0: float, omega0: float) -> np.ndarray:
        cands = super()._candidates(v0, omega0)
        return cands[cands[:, 0] <= max(v0, 0.0) + 1e-9]          # the nominal (first) is kept


class ReactiveServoTeacher(CameraServoTeacher):
    """CameraServoTeacher that keeps clear of people by what the camera shows
    (``TeacherConfig(regain="camera", forecast="constant-velocity", safety="yield")``): no
    candidate search, no forecast of routes.  The servo's steering stays; its speed is the
    fastest one up to the servo's that keeps every person in view ``reactive_radius`` away over
    ``reactive_horizon``, each walking on as it walks now (``Teacher._yield_command``).  A target
    that turns back towards the robot makes it back off while facing her; one that walks away is
    followed at the servo's law.  First 50 follow-only test episodes: TSR 0.46, CR 0.20: backing at
    0.3 m/s does not outrun a target that walks back where she cannot step aside (a hallway), so it
    is not a data teacher (2026-12-21 teacher-horizon report)."""

    def __init__(self, world, spec=None, config: ExpertConfig | None = None, follow_steps: int = FOLLOW_STEPS,
                 found_at: int | None = None, teacher_config: TeacherConfig | None = None):
        super().__init__(world, spec, config, follow_steps=follow_steps, found_at=found_at,
                         teacher_config=teacher_config or TeacherConfig(regain="camera", forecast="constant-velocity",
                                                                        safety="yield"))


# The simulator's drivers by the name the CLIs give them: gen_data --teacher and bench --policy
# (the privileged Expert is the benchmark's ceiling row, the teachers are what the policy imitates).
DRIVERS = {"expert": Expert, "teacher": Teacher, "teacher-servo": ServoTeacher,
           "teacher-servo-d": DistanceServoTeacher, "teacher-servo-c": CameraServoTeacher,
           "teacher-servo-cv": ForecastServoTeacher, "teacher-servo-r": ReactiveServoTeacher,
           "teacher-servo-h": ShortHorizonServoTeacher, "teacher-servo-b": BrakingServoTeacher}
