"""The expert's following planner on hand-built tracks (no MuJoCo): it keeps the
spec's following test, steps out of a person's way, and is deterministic."""
from __future__ import annotations

import math

import numpy as np

from uesf_sim_bridge.expert.follow_planner import FollowPlanner, PlannerConfig, segments_visible, view_grid
from uesf_sim_bridge.task.metrics import following_success
from uesf_sim_bridge.world.layout import Apartment, FloorStyle, Furniture, Room, Wall

DT = 0.1
T = 0.1


def _room(furniture=()):
    floor = FloorStyle("flat", (0.5, 0.5, 0.5), (0.5, 0.5, 0.5), 1.0)
    walls = [Wall((-T / 2, -T / 2, 12 + T / 2, T / 2)), Wall((-T / 2, 8 - T / 2, 12 + T / 2, 8 + T / 2)),
             Wall((-T / 2, -T / 2, T / 2, 8 + T / 2)), Wall((12 - T / 2, -T / 2, 12 + T / 2, 8 + T / 2)),
             Wall((6 - T / 2, 0, 6 + T / 2, 5))]
    return Apartment(0, [Room("living room", (0, 0, 12, 8), floor, 0)], walls, [], list(furniture),
                     (0.9, 0.9, 0.9), hub=0)


def _planner(apt, seed=0, **cfg):
    fine = apt.occupancy(resolution=0.05, inflate=0.0)
    import cv2
    clearance = cv2.distanceTransform(fine.free.astype(np.uint8), cv2.DIST_L2, 5) * fine.resolution
    return FollowPlanner(view_grid(apt), apt.occupancy(resolution=0.1, inflate=0.25), clearance, fine,
                         DT, 0.15, seed=seed, config=PlannerConfig(**cfg))


def _drive(planner, pose, tracks):
    """Closed loop against people tracks (T, N, 2): returns the robot poses (T, 3)."""
    h = planner.cfg.horizon_steps
    x, y, th = pose
    out = []
    for t in range(len(tracks) - h):
        v, om, _ = planner.act((x, y, th), tracks[t + 1:t + 1 + h])
        assert -0.3 <= v <= 1.2 and abs(om) <= 2.0
        th += om * DT
        x += v * math.cos(th - 0.5 * om * DT) * DT
        y += v * math.sin(th - 0.5 * om * DT) * DT
        out.append((x, y, th))
    return np.array(out)


def test_view_grid_blocks_walls_and_tall_furniture_only():
    tall = Furniture("wardrobe", 0, (8.0, 6.0, 9.0, 7.0), 2.0)
    low = Furniture("bed", 0, (2.0, 6.0, 4.0, 7.5), 0.5)
    g = view_grid(_room([tall, low]))
    a = np.array([[7.0, 6.5], [1.0, 6.8], [5.0, 2.0], [1.0, 1.0]])
    b = np.array([[10.0, 6.5], [5.0, 6.8], [7.0, 2.0], [3.0, 1.0]])
    # behind the wardrobe: hidden; over the low bed: seen; through the inner wall: hidden; open floor: seen
    assert segments_visible(g, a, b).tolist() == [False, True, False, True]


def test_follows_a_walker_round_a_wall_end_within_the_band():
    # The target walks north-east, round the end of the inner wall (x = 6, y < 5) and
    # south down its far side: the robot must keep it in view 1-3 m ahead.
    route = [(2.0, 2.0), (5.6, 5.5), (6.8, 5.5), (7.2, 1.5)]
    pts = [np.array(route[0])]
    for a, b in zip(route[:-1], route[1:]):
        a, b = np.array(a), np.array(b)
        n = int(np.linalg.norm(b - a) / (0.8 * DT))
        pts += [a + (b - a) * (k + 1) / n for k in range(n)]
    track = np.array(pts)[:, None, :]
    track = np.concatenate([track, np.repeat(track[-1:], 60, axis=0)])
    planner = _planner(_room())
    poses = _drive(planner, (0.8, 1.0, math.atan2(1.0, 1.2)), track)
    apt = _room()
    vis = view_grid(apt)
    ok = [following_success(p, track[t + 1, 0],
                            bool(segments_visible(vis, np.array([p[:2]]), track[t + 1, :1])[0]))
          for t, p in enumerate(poses)]
    assert np.mean(ok) >= 0.9, np.mean(ok)
    assert ok[-1]
    gaps = np.linalg.norm(poses[:, :2] - track[1:len(poses) + 1, 0], axis=1)
    assert gaps.min() > 0.5                                     # never a collision


def test_steps_out_of_the_way_of_a_person_walking_at_the_robot():
    # The robot follows the target east; a distractor walks west straight at the robot.
    n = 120
    target = np.column_stack([np.linspace(4.0, 4.0 + 0.7 * DT * n, n), np.full(n, 2.5)])
    other = np.column_stack([np.linspace(11.0, 11.0 - 1.0 * DT * n, n), np.full(n, 2.2)])
    tracks = np.stack([target, other], axis=1)
    planner = _planner(_room([]), seed=3)
    poses = _drive(planner, (2.2, 2.5, 0.0), tracks)
    d_other = np.linalg.norm(poses[:, :2] - tracks[1:len(poses) + 1, 1], axis=1)
    d_target = np.linalg.norm(poses[:, :2] - tracks[1:len(poses) + 1, 0], axis=1)
    assert d_other.min() > 0.5 and d_target.min() > 0.5


def test_planner_is_deterministic_for_a_seed():
    track = np.column_stack([np.linspace(3.0, 8.0, 80), np.full(80, 6.5)])[:, None, :]
    a = _drive(_planner(_room(), seed=5), (1.2, 6.5, 0.0), track)
    b = _drive(_planner(_room(), seed=5), (1.2, 6.5, 0.0), track)
    np.testing.assert_array_equal(a, b)
