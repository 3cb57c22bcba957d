"""Walkers: how people move, and the forecast of where they will be.

``Walker`` walks a route at constant speed with seeded pauses, then asks for a
new one; it steps aside for a robot in its way (``sidestep_offsets``, the rule
the world's ``PeopleForecast`` applies to planned robot tracks too, so the
forecast and the walkers agree).  Kinematic: no joints; the world re-poses the
avatar's limb geoms with ``Walker.swing``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .attributes import REF_HEIGHT

SPEED_RANGE = (0.6, 1.1)        # m/s (task-and-metrics.md)
PAUSE_RATE = 1.0 / 12.0         # pauses per second of walking (Poisson), our choice
PAUSE_DURATION = (0.5, 2.0)     # s
END_PAUSE = (0.0, 1.2)          # s standing still at the end of a route
TURN_RATE = 6.0                 # rad/s, how fast a walker turns to face its direction of travel
STRIDE = 1.25                   # m per full gait cycle at 1.70 m height (two steps)
SWING_AMPLITUDE = {"leg": 0.42, "arm": 0.38}   # rad at the extreme of the swing
SWING_FADE = 4.0                # 1/s, how fast the swing starts and stops
# Keeping clear of the robot (our choice; people step aside for a robot that is in
# their way, as people do, instead of walking into it): while the robot is within
# AVOID_RANGE and in front of a walker (within AVOID_HALF_ANGLE of its heading), the
# walker moves sideways, away from the robot, at SIDESTEP_SPEED, up to SIDESTEP_MAX
# from its route, where the world says the spot is free (a walker with no room on
# that side does not step aside); while the robot is beside or behind it within
# AVOID_RANGE it keeps that offset; otherwise it drifts back onto its route at
# RETURN_SPEED.  It never stops or turns back for the robot.
AVOID_RANGE = 1.5               # m, robot centre to walker centre
AVOID_HALF_ANGLE = math.radians(75.0)
SIDESTEP_SPEED = 0.6            # m/s
SIDESTEP_MAX = 0.75             # m
RETURN_SPEED = 0.3              # m/s
# m/s: how fast a walker whose offset runs into a wall or furniture (its route turns through a door)
# moves back towards its route; it may brush the obstacle for a few steps, it never jumps
SQUEEZE_SPEED = 1.0


def sidestep_offsets(offset: np.ndarray, prev_xy: np.ndarray, base: np.ndarray, yaw: np.ndarray,
                     robot_xy: np.ndarray | None, dt: float, free_at=None) -> np.ndarray:
    """One step of the keeping-clear rule (AVOID_RANGE ...) for many walkers at once.

    offset, prev_xy (where each walker stood before this step), base (its route point
    after this step's walking): (..., 2); yaw (after this step's turning): (...);
    robot_xy: (..., 2) or None (no robot: drift back); ``free_at(points (P, 2)) -> (P,)
    bool`` says where a person may stand (None: anywhere, and no stepping aside).
    Returns the new offsets (..., 2).  ``Walker`` steps with it, and the world's
    forecast applies it to whole batches of planned robot tracks, so both agree."""
    offset = np.asarray(offset, dtype=np.float64)
    prev_xy = np.broadcast_to(prev_xy, offset.shape)
    base = np.broadcast_to(base, offset.shape)
    yaw = np.broadcast_to(yaw, offset.shape[:-1])
    n = np.hypot(offset[..., 0], offset[..., 1])
    back = RETURN_SPEED * dt
    scale = np.where(n <= back, 0.0, 1.0 - back / np.maximum(n, 1e-12))
    want = offset * scale[..., None]                                     # drift back onto the route
    if robot_xy is not None and free_at is not None:
        rel = np.asarray(robot_xy, dtype=np.float64) - prev_xy
        dist = np.hypot(rel[..., 0], rel[..., 1])
        h = np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)
        near = (dist > 1e-6) & (dist < AVOID_RANGE)
        ahead = near & ((h * rel).sum(-1) > dist * math.cos(AVOID_HALF_ANGLE))   # in the way: step aside
        left = np.stack([-h[..., 1], h[..., 0]], axis=-1)
        side = np.where(((left * rel).sum(-1) >= 0.0)[..., None], -left, left)  # dead ahead: keep right
        step = offset + side * (SIDESTEP_SPEED * dt)
        sn = np.hypot(step[..., 0], step[..., 1])
        step = step * np.minimum(1.0, SIDESTEP_MAX / np.maximum(sn, 1e-12))[..., None]
        want = np.where(ahead[..., None], step, np.where(near[..., None], offset, want))   # beside: hold
    if free_at is None:
        return want
    # the first free choice: the wanted offset, the current one, the current one moved back towards the
    # route by SQUEEZE_SPEED; with none free that last one anyway: a walker never jumps (before, the
    # offset fell to half or none at once, up to 0.8 m in one step, into a robot beside it)
    n = np.hypot(offset[..., 0], offset[..., 1])
    squeeze = SQUEEZE_SPEED * dt
    squeezed = offset * np.where(n <= squeeze, 0.0, 1.0 - squeeze / np.maximum(n, 1e-12))[..., None]
    out = squeezed.copy()
    todo = np.ones(offset.shape[:-1], dtype=bool)
    for cand in (want, offset, squeezed):
        zero = ~cand.any(axis=-1)
        ok = zero.copy()
        ask = todo & ~zero
        if ask.any():
            ok[ask] = free_at(base[ask] + cand[ask])
        take = todo & ok
        out[take] = cand[take]
        todo &= ~take
    return out


@dataclass
class PeopleForecast:
    """Where people will be over the next T steps, for any planned robot track.

    The robot never changes how a walker walks its route (``Walker.walk``), only its
    sidestep, so the route part is forecast once (``base``, ``yaw``: copies of the
    walkers walk on) and the sidestep rule is applied per robot track afterwards."""
    base: np.ndarray          # (T, N, 2) route point of every walker after steps 1..T
    yaw: np.ndarray           # (T, N)
    offset: np.ndarray        # (N, 2) sidestep offsets now
    xy: np.ndarray            # (N, 2) positions now
    robot_xy: np.ndarray      # (2,) the robot now
    dt: float
    free_at: object = None    # free_at(points (P, 2)) -> (P,) bool, or None: nobody steps aside

    def positions(self, robot_tracks=None) -> np.ndarray:
        """(K, T', N, 2) people after steps 1..T' while the robot drives robot_tracks
        (K, T', 2), T' <= T (its position after each step; the last one is not needed);
        None: the robot stands where it is, and the result is (T, N, 2)."""
        t, n = self.base.shape[:2]
        if robot_tracks is None:
            tracks = np.broadcast_to(self.robot_xy, (1, t, 2))
        else:
            tracks = np.asarray(robot_tracks, dtype=np.float64)
            if tracks.ndim != 3 or tracks.shape[1] > t or tracks.shape[2] != 2:
                raise ValueError(f"robot_tracks must be (K, <={t}, 2), got {tracks.shape}")
            t = tracks.shape[1]
        k = len(tracks)
        out = np.empty((k, t, n, 2))
        offset = np.broadcast_to(self.offset, (k, n, 2))
        prev = np.broadcast_to(self.xy, (k, n, 2))
        for i in range(t):
            robot = np.broadcast_to(self.robot_xy if i == 0 else tracks[:, i - 1, None, :], (k, n, 2))
            offset = sidestep_offsets(offset, prev, self.base[i], self.yaw[i], robot, self.dt, self.free_at)
            prev = out[:, i] = self.base[i] + offset
        return out[0] if robot_tracks is None else out


class Walker:
    """Kinematic walker: constant speed along a polyline, seeded pauses, then a new route.

    ``replan(rng, xy) -> (N, 2) waypoints`` supplies the next route when one is done
    (the world plans along shortest paths to a random room).  ``free_at(points (P, 2))
    -> (P,) bool`` says where a person may stand; with it, ``step(dt, robot_xy)`` steps aside for a
    robot in the walker's way (AVOID_RANGE ...).  ``xy`` = ``base`` (the point on
    the route) + ``offset`` (the sidestep)."""

    def __init__(self, route, speed: float, pause_seed: int, replan=None, height: float = REF_HEIGHT,
                 free_at=None):
        pts = np.asarray(route, dtype=np.float64).reshape(-1, 2)
        if len(pts) == 0:
            raise ValueError("Walker needs a route with at least one waypoint")
        if not np.isfinite(pts).all():
            raise ValueError("Walker route has non-finite waypoints")
        if not 0.0 < speed <= 3.0:
            raise ValueError(f"Walker speed must be in (0, 3] m/s, got {speed}")
        # pauses and later routes are seeded by the person's pause seed alone
        self.rng = np.random.default_rng(int(pause_seed))
        self.speed = float(speed)
        self.replan = replan
        self.free_at = free_at
        self.stride = STRIDE * height / REF_HEIGHT
        self.base = pts[0].copy()
        self.offset = np.zeros(2)
        self.xy = pts[0].copy()
        self.route = pts
        self.next_i = 1
        d = pts[1] - pts[0] if len(pts) > 1 else np.array([1.0, 0.0])
        self.yaw = float(math.atan2(d[1], d[0]))
        self.pause_left = 0.0
        self.gait = 0.0               # rad, gait phase
        self.swing_gain = 0.0         # 0 standing .. 1 full swing
        self.moving = False
        self.routes_done = 0          # how many routes finished (0 while on the first one)

    def _new_route(self):
        self.routes_done += 1
        self.pause_left = float(self.rng.uniform(*END_PAUSE))
        if self.replan is None:       # no planner: walk the route back
            self.route = self.route[::-1].copy()
        else:
            r = np.asarray(self.replan(self.rng, self.base), dtype=np.float64).reshape(-1, 2)
            self.route = r if len(r) >= 2 else np.vstack([self.base, self.base])
        self.next_i = 1

    def step(self, dt: float, robot_xy=None) -> None:
        """Advance ``dt`` seconds; ``robot_xy`` (x, y) or None: the robot to keep clear of."""
        self.walk(dt)
        self._sidestep(dt, robot_xy)
        if self.moving:
            self.gait = (self.gait + 2 * math.pi * self.speed * dt / self.stride) % (2 * math.pi)
        # the swing fades in when walking starts and out when the walker stands still
        target = 1.0 if self.moving else 0.0
        self.swing_gain += max(-SWING_FADE * dt, min(SWING_FADE * dt, target - self.swing_gain))

    def walk(self, dt: float) -> None:
        """Advance ``base`` and ``yaw`` along the route by ``dt`` seconds (pauses and new
        routes included); the robot never changes this part, only ``offset``."""
        self.moving = False
        if self.pause_left > 0.0:
            self.pause_left = max(0.0, self.pause_left - dt)
        elif self.rng.random() < PAUSE_RATE * dt:
            self.pause_left = float(self.rng.uniform(*PAUSE_DURATION))
        else:
            budget = self.speed * dt
            heading = None
            while budget > 1e-9:
                if self.next_i >= len(self.route):
                    self._new_route()
                    if self.pause_left > 0.0:
                        break
                    continue
                target = self.route[self.next_i]
                d = target - self.base
                dist = float(math.hypot(d[0], d[1]))
                if dist > 1e-9:
                    heading = math.atan2(d[1], d[0])
                if dist <= budget:
                    self.base = target.copy()
                    budget -= dist
                    self.next_i += 1
                else:
                    self.base = self.base + d * (budget / dist)
                    budget = 0.0
                self.moving = True
            if heading is not None:
                err = (heading - self.yaw + math.pi) % (2 * math.pi) - math.pi
                self.yaw += max(-TURN_RATE * dt, min(TURN_RATE * dt, err))
                self.yaw = (self.yaw + math.pi) % (2 * math.pi) - math.pi

    def _sidestep(self, dt: float, robot_xy) -> None:
        """Update ``offset`` (see AVOID_RANGE) and ``xy``; a spot that is not free is never taken."""
        robot = None if robot_xy is None else np.asarray(robot_xy, dtype=np.float64)[None, :2]
        self.offset = sidestep_offsets(self.offset[None], self.xy[None], self.base[None], np.array([self.yaw]),
                                       robot, dt, self.free_at)[0]
        self.xy = self.base + self.offset

    def swing(self, kind: str) -> float:
        """Current swing angle (rad) of a limb of sign +1 of this kind."""
        return SWING_AMPLITUDE[kind] * self.swing_gain * math.sin(self.gait)
