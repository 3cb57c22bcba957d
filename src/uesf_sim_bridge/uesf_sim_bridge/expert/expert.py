"""The privileged expert: it knows the map and where every person will be.

Seek: the shortest path to the target's CURRENT position, replanned every step
(a geodesic distance field on the robot-inflated occupancy grid, cached per
goal cell), followed by pure pursuit; it slows down near walls and in turns,
and turns to face the target once close.  People are kept out of
COLLISION_DISTANCE_M by checking candidate commands against the people's exact
forecast for a standing robot (``World.predict_people``).  Follow: sampling
model-predictive control, every plan scored against the people's forecast answer
to it (``World.people_forecast``) with the spec's own following test
(``follow_planner.FollowPlanner``); when no sampled plan sees the target within
its horizon, a reactive follower drives to a viewpoint or along the path.

    ex = Expert(world, spec)
    v, omega = ex.act()          # before each world.step
    ex.stage                     # z_t: 0 seek, 1 follow (found held once)

``future_waypoints`` turns a recorded pose trajectory into the M = 10 expert
waypoints in the robot frame at t (the dataset's labels).

Plain Python + numpy; no rclpy.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..task.metrics import (
    COLLISION_DISTANCE_M,
    FOLLOW_STEPS,
    GRID_RESOLUTION_M,
    ROBOT_RADIUS_M,
    bearing,
    found,
    observe,
    wrap_angle,
)
from ..world import robot as robot_mod
from ..world.layout import walls_grid
from ..world.robot import OMEGA_MAX, V_MAX, V_MIN  # the spec's command limits
from .follow_planner import FollowPlanner, view_grid

NUM_WAYPOINTS = 10             # M, the model's horizon
VIEW_RADII = (1.3, 1.8, 2.4)   # m, rings around a hidden target searched for a viewpoint
VIEW_ANGLES = 24               # samples per ring
FORECAST_STEPS = 40            # people forecast steps, made afresh every step (people step aside for the robot)


@dataclass
class ExpertConfig:
    """Controller constants (metres, seconds, radians)."""

    plan_margin: float = 0.12        # extra inflation beyond the robot radius for planning
    lookahead: float = 0.8           # pure-pursuit lookahead along the path
    k_omega: float = 3.0             # omega = k_omega * heading error
    turn_in_place: float = math.radians(70.0)   # heading error above which v = 0
    wall_slow_clearance: float = 0.45  # below this obstacle clearance (centre) v is scaled down
    wall_min_scale: float = 0.5      # slowest fraction of V_MAX near walls
    approach_distance: float = 1.3   # seek: close in to this distance when the target is visible
    approach_gain: float = 1.2       # seek: v = gain * (d - approach_distance) when close
    follow_distance: float = 1.7     # follow: keep this far behind (path length)
    regain_distance: float = 1.6     # follow, target out of view: close in to this path length
    regain_lookahead: float = 1.2    # follow, target out of view: pursuit lookahead (cuts corners)
    follow_gain: float = 1.0         # follow: v = target speed + gain * (d - follow_distance)
    # weight of the target's speed (away from the robot) in the follow law; 0 makes v a function of
    # the distance alone, which one camera frame shows (DistanceServoTeacher)
    speed_feedforward: float = 1.0
    # People: the nominal command is checked by rolling every candidate (v, omega) out
    # for `horizon` seconds against people predicted at constant velocity; the one with
    # the least cost (deviation from the nominal + proximity penalties) is applied.
    horizon: float = 2.5             # s of look-ahead for people
    person_safe: float = 0.8         # distractors: penalise predicted distances below this
    target_safe: float = 1.15        # target: below this following steps fail (1.0 m band)
    person_weight: float = 60.0      # weight of the squared proximity shortfall
    wall_horizon: float = 0.8        # s over which a candidate must stay in free space
    wall_weight: float = 5.0         # cost per rollout step inside an obstacle
    switch_steps: int = 5            # candidate rollouts: first command for 0.5 s, then tracking
    speed_only_cost: float = 1.0     # a speed-only change is taken when its people cost is below this
    facing_weight: float = 5.0       # evasive search while following: weight of losing the target
    dev_weight: float = 1.0          # weight of the deviation from the nominal command
    n_v: int = 11                    # candidate grid over [V_MIN, V_MAX]
    n_omega: int = 17                # candidate grid over [-OMEGA_MAX, OMEGA_MAX]

    def __post_init__(self):
        if min(self.person_safe, self.target_safe) <= COLLISION_DISTANCE_M:
            raise ValueError(f"person_safe/target_safe ({self.person_safe}, {self.target_safe}) must exceed the "
                             f"collision distance {COLLISION_DISTANCE_M} m")
        if not 0 < self.lookahead <= 3.0:
            raise ValueError(f"lookahead must be in (0, 3] m, got {self.lookahead}")
        if self.follow_distance < 1.0 or self.follow_distance > 3.0:
            raise ValueError("follow_distance must lie in the success band [1, 3] m")
        if not 0.0 <= self.speed_feedforward <= 1.0:
            raise ValueError(f"speed_feedforward must be in [0, 1], got {self.speed_feedforward}")
        if self.follow_gain <= 0:
            raise ValueError(f"follow_gain must be > 0, got {self.follow_gain}")


def _lookahead_point(path: np.ndarray, xy, distance: float) -> np.ndarray:
    """The point ``distance`` metres along ``path`` (N, 2) from its start (or its end)."""
    left = distance
    for a, b in zip(path[:-1], path[1:]):
        seg = float(np.linalg.norm(b - a))
        if seg >= left and seg > 0:
            return a + (b - a) * (left / seg)
        left -= seg
    return path[-1]


def _advance_along(xy: np.ndarray, route: np.ndarray, step: float, steps: int) -> np.ndarray:
    """(steps, 2) positions walking ``step`` metres per step from xy through ``route`` (K, 2),
    standing still at its end."""
    pts = np.vstack([xy[None], route.reshape(-1, 2)])
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])                    # (K+1,)
    s = np.minimum(np.arange(1, steps + 1) * step, cum[-1])           # (steps,)
    if cum[-1] <= 0.0:
        return np.repeat(xy[None], steps, axis=0)
    return np.column_stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])])


def _path_length(path: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) if len(path) > 1 else 0.0


class Expert:
    """Privileged seek-and-follow controller for one episode (see module doc)."""

    def __init__(self, world, spec=None, config: ExpertConfig | None = None, follow_steps: int = FOLLOW_STEPS,
                 found_at: int | None = None):
        """``found_at``: the step at which found(t) already held (follow-only mode: 0); None =
        seek first."""
        self.world = world
        self.follow_steps = int(follow_steps)   # F of the episode (its last following step decides success)
        self.spec = spec
        self.cfg = config or ExpertConfig()
        apt = getattr(world, "apartment", None) or getattr(world, "apt")
        self.grid = apt.occupancy(resolution=GRID_RESOLUTION_M,
                                  inflate=ROBOT_RADIUS_M + self.cfg.plan_margin)
        self.fallback_grid = apt.occupancy(resolution=GRID_RESOLUTION_M, inflate=ROBOT_RADIUS_M)
        free0 = apt.occupancy(resolution=GRID_RESOLUTION_M, inflate=0.0)
        # (H, W) metres from each cell centre to the nearest wall/furniture cell.
        self._clearance = cv2.distanceTransform(free0.free.astype(np.uint8), cv2.DIST_L2, 5) \
            * free0.resolution
        self._clear_grid = free0
        self._walls = walls_grid(apt)        # line of sight past walls (viewpoints)
        self.stage = 0 if found_at is None else 1
        self.found_at = found_at         # world step count at which found first held
        self._last_target = None
        self._cv_last = None             # (step_count, (N, 2) positions) of the last constant-velocity forecast
        self._forecast = None            # (step_count at t, PeopleForecast, (T, N, 2) standing-robot positions)
        self.planner = None
        if hasattr(world, "people_forecast"):
            seed = int(getattr(spec, "seed", 0) or 0)
            fine = apt.occupancy(resolution=0.05, inflate=0.0)
            clearance = cv2.distanceTransform(fine.free.astype(np.uint8), cv2.DIST_L2, 5) * fine.resolution
            self.planner = FollowPlanner(view_grid(apt), self.fallback_grid, clearance, fine,
                                         world.dt, robot_mod.CAMERA_FORWARD, seed=seed,
                                         servo_tau=(robot_mod.SERVO_TAU_LINEAR, robot_mod.SERVO_TAU_YAW))

    # ------------------------------------------------------------------ helpers
    def _update_stage(self, pose) -> None:
        if self.stage == 0:
            obs = observe(self.world)
            if found(pose, obs.target_torso, obs.line_of_sight):
                self.stage = 1
                self.found_at = int(self.world.step_count)   # the evaluator's found step

    def _path(self, pose, goal) -> np.ndarray:
        path = self.grid.shortest_path(pose[:2], goal)
        if len(path) < 2:
            path = self.fallback_grid.shortest_path(pose[:2], goal)
        if len(path) < 2:
            path = np.array([pose[:2], goal], dtype=float)   # straight line as a last resort
        return path

    def _clearance_at(self, xy) -> float:
        r, c = self._clear_grid.world_to_cell(float(xy[0]), float(xy[1]))
        if not self._clear_grid.in_bounds(r, c):
            return 0.0
        return float(self._clearance[r, c])

    def _wall_scale(self, xy) -> float:
        clear = self._clearance_at(xy)
        frac = (clear - ROBOT_RADIUS_M) / max(self.cfg.wall_slow_clearance - ROBOT_RADIUS_M, 1e-6)
        return float(np.clip(frac, self.cfg.wall_min_scale, 1.0))

    def _pursuit(self, pose, path: np.ndarray) -> tuple[float, float]:
        """(v, omega) towards the lookahead point of ``path``."""
        goal = _lookahead_point(path, pose[:2], self.cfg.lookahead)
        alpha = bearing(pose, goal)
        omega = self.cfg.k_omega * alpha
        turn = max(0.0, 1.0 - abs(alpha) / self.cfg.turn_in_place)
        v = V_MAX * turn * self._wall_scale(pose[:2])
        return v, omega

    def _people_forecast(self, steps: int):
        """World.people_forecast for at least ``steps`` (and FORECAST_STEPS) steps, made
        once per step (people step aside for the robot, so a forecast made at one step
        does not hold at the next) with its standing-robot positions (T, N, 2); None
        without it."""
        if not hasattr(self.world, "people_forecast"):
            return None
        now = int(self.world.step_count)
        if self._forecast is not None:
            t0, fc, block = self._forecast
            if now == t0 and steps <= len(block):
                return fc, block
        fc = self.world.people_forecast(max(steps, FORECAST_STEPS))
        self._forecast = (now, fc, fc.positions())
        return self._forecast[1:]

    def _exact_people(self, steps: int) -> np.ndarray | None:
        """(steps, N, 2) people positions after each of the next ``steps`` steps while the
        robot stands still (see _people_forecast); None without a forecast."""
        got = self._people_forecast(steps)
        return None if got is None else got[1][:steps]

    def _predict_people(self, steps: int) -> np.ndarray:
        """(T, N, 2) predicted positions of every person at t = 1..T steps.

        Exact with World.people_forecast (for a robot that stands still).  Otherwise,
        with World.remaining_routes / people_speeds / people_pause_left: each person
        walks the rest of its current route at its speed after the pause it is in
        (future pauses and the next route unknown: it stands at the end of its route).
        Without those: constant velocity.
        """
        exact = self._exact_people(steps)
        if exact is not None:
            return exact
        people = self.world.people_poses()
        routes = self.world.remaining_routes() if hasattr(self.world, "remaining_routes") else None
        if routes is None or len(routes) != len(people):
            return self._constant_velocity_forecast(steps)
        dt = self.world.dt
        out = np.empty((steps, len(people), 2))
        speeds = np.asarray(self.world.people_speeds(), dtype=float)              # (N,)
        pauses = np.asarray(self.world.people_pause_left(), dtype=float)          # (N,) s
        for i, route in enumerate(routes):
            route = np.asarray(route, dtype=float).reshape(-1, 2)
            wait = min(int(math.ceil(pauses[i] / dt)), steps)                      # steps still paused
            walk = _advance_along(route[0], route[1:], speeds[i] * dt, steps - wait)
            out[:, i] = np.vstack([np.repeat(route[:1], wait, axis=0), walk]) if wait else walk
        return out

    def _constant_velocity_forecast(self, steps: int) -> np.ndarray:
        """(T, N, 2): every person walks on at the velocity it had since the previous call (what
        two frames show), with no knowledge of its route, pauses or turns."""
        people = np.asarray(self.world.people_poses(), dtype=float)[:, :2]         # (N, 2)
        now = int(self.world.step_count)
        prev = self._cv_last
        if prev is not None and len(prev[1]) == len(people) and now > prev[0]:
            vel = (people - prev[1]) / (now - prev[0])                             # per step
        else:
            vel = np.zeros_like(people)
        self._cv_last = (now, people.copy())
        return people[None] + np.arange(1, steps + 1)[:, None, None] * vel[None]

    def _candidates(self, v0: float, omega0: float) -> np.ndarray:
        """(C, 3): (v, omega) for the first phase, then speed v2 while tracking; nominal first.
        The omega grid includes omega0, so speed-only changes are candidates too."""
        vs = np.linspace(V_MIN, V_MAX, self.cfg.n_v)
        oms = np.append(np.linspace(-OMEGA_MAX, OMEGA_MAX, self.cfg.n_omega), omega0)
        grid = np.array(np.meshgrid(vs, oms, (0.0, 1.0), indexing="ij")).reshape(3, -1).T
        grid[:, 2] *= grid[:, 0]                     # v2 in {0, v}
        return np.vstack([[v0, omega0, v0], grid])

    def _rollout(self, pose, cands: np.ndarray, steps: int, switch: int, track=None):
        """(C, T, 2) positions and (C, T) headings.

        (v, omega) for ``switch`` steps, then the follow law towards ``track``
        (T, 2) (the predicted target), or straight on at speed v2 when ``track``
        is None.
        """
        dt = self.world.dt
        x = np.full(len(cands), pose[0])
        y = np.full(len(cands), pose[1])
        th = np.full(len(cands), pose[2])
        xy = np.empty((len(cands), steps, 2))
        heading = np.empty((len(cands), steps))
        for t in range(steps):
            if t < switch:
                v, om = cands[:, 0], cands[:, 1]
            elif track is None:
                v, om = cands[:, 2], 0.0
            else:   # the follow law itself: face the target, hold follow_distance
                rel_x, rel_y = track[t, 0] - x, track[t, 1] - y
                err = (np.arctan2(rel_y, rel_x) - th + np.pi) % (2 * np.pi) - np.pi
                om = np.clip(self.cfg.k_omega * err, -OMEGA_MAX, OMEGA_MAX)
                v = self.cfg.follow_gain * (np.hypot(rel_x, rel_y) - self.cfg.follow_distance)
                v = np.clip(v, V_MIN, V_MAX) * np.clip(1.0 - np.abs(err) / self.cfg.turn_in_place, 0.0, 1.0)
            th = th + om * dt
            x = x + v * np.cos(th) * dt
            y = y + v * np.sin(th) * dt
            xy[:, t, 0], xy[:, t, 1], heading[:, t] = x, y, th
        return xy, heading

    def _wall_steps(self, traj: np.ndarray) -> np.ndarray:
        """(C,) rollout steps inside the robot-inflated obstacles."""
        return (~self.fallback_grid.free_at(traj)).sum(axis=1)

    def _person_cost(self, traj: np.ndarray, future: np.ndarray, t: np.ndarray,
                     tracking: bool) -> np.ndarray:
        """(C,) penalty for predicted distances below the safe radii (nearer in time = worse).
        The target gets the wider radius only while it is tracked in view (band edge)."""
        cfg = self.cfg
        d = np.linalg.norm(traj[:, :, None, :] - future[None], axis=-1)          # (C, T, N)
        safe = np.full(future.shape[1], cfg.person_safe)
        safe[0] = cfg.target_safe if tracking else cfg.person_safe
        weight = np.exp(-t / cfg.horizon)[None, :, None]                          # (1, T, 1)
        shortfall = np.clip(safe[None, None, :] - d, 0.0, None)
        hard = (d < COLLISION_DISTANCE_M + 0.1) * weight                           # (C, T, N)
        return cfg.person_weight * ((shortfall ** 2) * weight + 10.0 * hard).sum(axis=(1, 2))

    def _facing_cost(self, traj, heading, target, t) -> np.ndarray:
        """(C,) time-weighted bearing error [rad] beyond the facing cone to the predicted target (T, 2)."""
        rel = target[None] - traj                                                   # (C, T, 2)
        err = np.abs((np.arctan2(rel[..., 1], rel[..., 0]) - heading + np.pi) % (2 * np.pi) - np.pi)
        weight = np.exp(-t / self.cfg.horizon)[None, :]
        return (np.clip(err - math.radians(25.0), 0.0, None) * weight).sum(axis=1)

    def _safe_command(self, pose, v0: float, omega0: float, visible: bool) -> tuple[float, float]:
        """The candidate with the least cost: deviation from (v0, omega0), people, walls,
        and (following a visible target) the facing cone and distance band.  Outside
        the follow phase the nominal command is kept whenever it is safe."""
        cfg = self.cfg
        dt = self.world.dt
        steps = max(1, int(round(cfg.horizon / dt)))
        future = self._predict_people(steps)                                       # (T, N, 2)
        cands = self._candidates(v0, omega0)                                        # (C, 3)
        tracking = self.stage == 1 and visible
        traj, heading = self._rollout(pose, cands, steps, switch=cfg.switch_steps)
        if tracking:
            # Also every first command followed by the follow law (facing the target):
            # the nominal first, so person[0] is the nominal follow behaviour.
            t_traj, t_head = self._rollout(pose, cands, steps, switch=cfg.switch_steps,
                                           track=future[:, 0])
            cands = np.vstack([cands, cands])
            traj, heading = np.concatenate([t_traj, traj]), np.concatenate([t_head, heading])
        t = np.arange(1, steps + 1) * dt                                            # (T,)
        person = self._person_cost(traj, future, t, tracking)
        if person[0] == 0.0:
            return float(v0), float(omega0)          # the nominal command is safe: keep it
        walls = self._wall_steps(traj[:, :max(1, int(round(cfg.wall_horizon / dt)))])
        dev = ((cands[:, 0] - v0) / (V_MAX - V_MIN)) ** 2 + ((cands[:, 1] - omega0) / (2 * OMEGA_MAX)) ** 2
        cost = cfg.dev_weight * dev + person + cfg.wall_weight * walls
        # Prefer changing only the speed (the nominal steering keeps the target in view)
        # when some speed makes the command safe; otherwise search every command.
        same_turn = np.isclose(cands[:, 1], omega0)
        safe_turn = same_turn & (person <= cfg.speed_only_cost)
        if safe_turn.any():
            pool = np.flatnonzero(safe_turn)
        else:
            pool = np.arange(len(cands))
            if tracking:   # an evasive turn should still keep the target in the camera cone
                cost = cost + cfg.facing_weight * self._facing_cost(traj, heading, future[:, 0], t)
        k = int(pool[np.argmin(cost[pool])])
        return float(cands[k, 0]), float(cands[k, 1])

    # ------------------------------------------------------------------ phases
    def _seek(self, pose, target_xy, visible: bool) -> tuple[float, float]:
        d = math.hypot(target_xy[0] - pose[0], target_xy[1] - pose[1])
        if visible and d < self.cfg.approach_distance + 1.2:
            alpha = bearing(pose, target_xy)
            v = self.cfg.approach_gain * (d - self.cfg.approach_distance)
            v *= max(0.0, 1.0 - abs(alpha) / self.cfg.turn_in_place)
            return v, self.cfg.k_omega * alpha
        return self._pursuit(pose, self._path(pose, target_xy))

    def _target_speed(self, target_pose, pose) -> float:
        """The target's speed away from the robot [m/s] (negative: coming closer)."""
        if self._last_target is None:
            speed = 0.0
        else:
            vel = (np.asarray(target_pose[:2]) - np.asarray(self._last_target[:2])) / self.world.dt
            away = np.asarray(target_pose[:2]) - np.asarray(pose[:2])
            speed = float(vel @ away / max(np.linalg.norm(away), 1e-6))
        self._last_target = tuple(target_pose)
        return speed

    def _follow(self, pose, target_pose, visible: bool, speed: float) -> tuple[float, float]:
        """In view: face the target and hold follow_distance.  Out of view: close in
        along the path (to regain the view quickly)."""
        cfg = self.cfg
        target_xy = target_pose[:2]
        if visible:
            alpha = bearing(pose, target_xy)
            d = math.dist(pose[:2], target_xy)
            v = cfg.speed_feedforward * speed + cfg.follow_gain * (d - cfg.follow_distance)
            v = min(v, V_MAX * max(0.0, 1.0 - abs(alpha) / cfg.turn_in_place))
            return v, cfg.k_omega * alpha
        view = self._viewpoint(pose, target_xy)
        if view is not None:   # drive to the nearest place that sees the target past the walls
            path = self._path(pose, view)
            alpha = bearing(pose, _lookahead_point(path, pose[:2], cfg.lookahead))
            v = min(V_MAX, cfg.approach_gain * max(_path_length(path), 0.3))
            v = min(v * max(0.0, 1.0 - abs(alpha) / cfg.turn_in_place), V_MAX * self._wall_scale(pose[:2]))
            return v, cfg.k_omega * alpha
        path = self._path(pose, target_xy)
        d = max(_path_length(path), math.dist(pose[:2], target_xy))
        alpha = bearing(pose, _lookahead_point(path, pose[:2], cfg.regain_lookahead))
        v = cfg.speed_feedforward * max(speed, 0.0) + cfg.follow_gain * (d - cfg.regain_distance)
        v = min(v, V_MAX * max(0.0, 1.0 - abs(alpha) / cfg.turn_in_place), V_MAX * self._wall_scale(pose[:2]))
        return v, cfg.k_omega * alpha

    def _viewpoint(self, pose, target_xy):
        """The free point 1.3-2.4 m from the target that sees it past the walls and is
        the shortest drive from the robot; None if there is none."""
        ang = np.linspace(-math.pi, math.pi, VIEW_ANGLES, endpoint=False)
        pts = np.concatenate([np.column_stack([target_xy[0] + r * np.cos(ang), target_xy[1] + r * np.sin(ang)])
                              for r in VIEW_RADII])                                    # (K, 2)
        g = self.grid
        rows = np.floor((pts[:, 1] - g.origin[1]) / g.resolution).astype(np.int64)
        cols = np.floor((pts[:, 0] - g.origin[0]) / g.resolution).astype(np.int64)
        ok = (rows >= 0) & (cols >= 0) & (rows < g.shape[0]) & (cols < g.shape[1])
        ok[ok] = g.free[rows[ok], cols[ok]]
        ok &= np.array([self._walls.line_of_sight(p, target_xy) if o else False for p, o in zip(pts, ok)])
        if not ok.any():
            return None
        field = g.distance_field(pose[:2])                                          # (H, W) m
        cost = np.where(ok, field[np.clip(rows, 0, g.shape[0] - 1), np.clip(cols, 0, g.shape[1] - 1)], np.inf)
        k = int(np.argmin(cost))
        return pts[k] if np.isfinite(cost[k]) else None

    # ------------------------------------------------------------------ API
    def act(self) -> tuple[float, float]:
        """(v, omega) for the next control step, within the spec's limits."""
        pose = tuple(float(x) for x in self.world.robot_pose())
        self._update_stage(pose)
        target_pose = np.asarray(self.world.people_poses(), dtype=float)[0]
        speed = self._target_speed(target_pose, pose)
        obs = observe(self.world)
        target_xy = (float(obs.target_torso[0]), float(obs.target_torso[1]))
        if self.stage == 0:
            v, omega = self._seek(pose, target_xy, obs.line_of_sight)
        else:
            if self.planner is not None:
                fc, people = self._people_forecast(self.planner.cfg.horizon_steps)
                final = self.found_at + self.follow_steps - int(self.world.step_count) - 1
                velocity = self.world.robot_velocity() if hasattr(self.world, "robot_velocity") else None
                v, omega, hopeful = self.planner.act(pose, people, final, fc, velocity)
                if hopeful:
                    return float(np.clip(v, V_MIN, V_MAX)), float(np.clip(omega, -OMEGA_MAX, OMEGA_MAX))
                self.planner.reset()
            v, omega = self._follow(pose, target_pose, obs.line_of_sight, speed)
        v, omega = float(np.clip(v, V_MIN, V_MAX)), float(np.clip(omega, -OMEGA_MAX, OMEGA_MAX))
        v, omega = self._safe_command(pose, v, omega, obs.line_of_sight)
        return float(np.clip(v, V_MIN, V_MAX)), float(np.clip(omega, -OMEGA_MAX, OMEGA_MAX))


def future_waypoints(poses: np.ndarray, t: int, m: int = NUM_WAYPOINTS) -> tuple[np.ndarray, np.ndarray]:
    """Waypoint i = pose at t + i (i = 1..m) in the robot frame at t.

    poses: (T, 3) x, y, yaw of the expert trajectory, one per control step.
    Returns (m, 3) float x fwd, y left, theta ccw and a (m,) bool validity mask
    (False past the end of the trajectory; those rows are zero).
    """
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 2 or poses.shape[1] != 3:
        raise ValueError(f"poses must be (T, 3), got {poses.shape}")
    if not 0 <= t < len(poses):
        raise ValueError(f"t={t} outside the trajectory of {len(poses)} poses")
    x0, y0, th0 = poses[t]
    c, s = math.cos(th0), math.sin(th0)
    out = np.zeros((m, 3))
    mask = np.zeros(m, dtype=bool)
    for i in range(1, m + 1):
        if t + i >= len(poses):
            break
        dx, dy = poses[t + i, 0] - x0, poses[t + i, 1] - y0
        out[i - 1] = (c * dx + s * dy, -s * dx + c * dy, wrap_angle(poses[t + i, 2] - th0))
        mask[i - 1] = True
    return out, mask


def command_waypoints(v: float, omega: float, dt: float, m: int = NUM_WAYPOINTS) -> np.ndarray:
    """Waypoint i = the pose after driving the constant command (v, omega) for i * dt from the
    origin (a unicycle arc), in that frame: (m, 3) x fwd, y left, theta ccw.  The label of an
    on-policy state (gen_data --driver): the teacher's command there, held for the horizon;
    ``waypoints_to_velocity`` inverts it to (v, omega) exactly."""
    t = np.arange(1, m + 1) * float(dt)
    theta = float(omega) * t
    if abs(omega) < 1e-9:
        x, y = float(v) * t, np.zeros(m)
    else:
        r = float(v) / float(omega)
        x, y = r * np.sin(theta), r * (1.0 - np.cos(theta))
    return np.stack([x, y, theta], axis=1)
