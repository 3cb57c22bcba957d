"""Drawing episodes from seeds: ``generate_episode(split, setting, index)``.

    spec = generate_episode("test", "multi", 42)        # -> EpisodeSpec "test-multi-0042"

An episode is fixed by (split, setting, index): every random choice comes from
one numpy Generator seeded from those three, so a list "test single 0..499"
names exactly the same episodes on every machine (given EPISODE_VERSION and the
same world code; the published manifest under data/ holds a hash per episode to
catch drift).  Train, val and test draw scenes from disjoint seed ranges
(the paper's 543 / 77 / 157 scene split).  The order of the draws is part of
the episode: a change to it changes every digest of the manifest.

Constraints every drawn episode meets (task-and-metrics.md; ``episodes.check_episode``
checks a spec against them):
- the target is NOT in view at step 0: outside the 90 deg HFOV (with a margin
  for the torso's width) or no line of sight from the camera;
- geodesic start distance robot -> target >= 3 m on the robot-inflated grid;
- multi-person: 2-7 distractors, each differing from the target in >= 1 named
  attribute; with >= 3 distractors, one shares >= 2 named attributes; every
  distractor route crosses (passes within ROUTE_CROSS_M of) the target's route.

Plain Python + numpy; no rclpy.
"""
from __future__ import annotations

import math
import random
from dataclasses import dataclass

import numpy as np

from ..world import people as people_mod
from ..world.layout import generate_apartment, walls_grid
from ..world.people import DESCRIBABLE_FIELDS, PersonAttributes
from . import instructions as instr
from .metrics import GRID_RESOLUTION_M, ROBOT_RADIUS_M, bearing
from .spec import (
    PERSON_SPEED_RANGE,
    ROUND_DIGITS,
    EpisodeError,
    EpisodeSpec,
    PersonEntry,
    check_split_setting,
    episode_id,
    parse_episode_id,
)

# Disjoint scene-seed ranges per split: (first seed, number of scenes); the paper's 543/77/157.
SCENE_SEEDS = {"train": (0, 543), "val": (100_000, 77), "test": (200_000, 157)}
START_GEODESIC_MIN_M = 3.0     # the spec: geodesic start distance >= 3 m
HFOV_RAD = math.radians(90.0)  # robot camera horizontal field of view
TORSO_HALF_WIDTH_M = 0.25      # widens the out-of-view margin: no part of the torso in the FOV
VIEW_MARGIN_RAD = math.radians(5.0)  # extra angular margin beyond the torso width
DISTRACTORS_MIN, DISTRACTORS_MAX = 2, 7   # multi-person setting
HARD_DISTRACTOR_FROM = 3       # with >= 3 distractors one shares >= 2 named attributes
HARD_SHARED_MIN = 2
ROUTE_CROSS_M = 0.6            # two routes "cross" when they pass within this distance
PERSON_START_CLEARANCE_M = 1.5   # no person starts this close to the robot
ROUTE_MIN_LENGTH_M = 4.0       # a route shorter than this is resampled
NAMED_MIN, NAMED_MAX = 3, 5    # attributes an instruction names
ATTEMPTS_PER_SCENE = 40        # sampling attempts before moving to the next scene seed
SCENE_ATTEMPTS = 10            # scenes tried per episode index

_SPLIT_CODES = {"train": 1, "val": 2, "test": 3}
_SETTING_CODES = {"single": 1, "multi": 2}


# --------------------------------------------------------------------------- seeds
def episode_seed(split: str, setting: str, index: int) -> int:
    ss = np.random.SeedSequence([_SPLIT_CODES[split], _SETTING_CODES[setting], int(index)])
    return int(ss.generate_state(1, dtype=np.uint32)[0])


def scene_seed_for(split: str, index: int, attempt: int = 0) -> int:
    first, count = SCENE_SEEDS[split]
    return first + (int(index) + attempt * 7919) % count   # 7919 prime: a retry lands elsewhere


def split_of_scene(scene_seed: int) -> str | None:
    for split, (first, count) in SCENE_SEEDS.items():
        if first <= scene_seed < first + count:
            return split
    return None


# --------------------------------------------------------------------------- attributes
ALWAYS_NAMED = ("gender", "top_color")   # every instruction says man/woman and a top colour


def _attrs(d: dict):
    return people_mod.PersonAttributes.from_dict(d)


def choose_named(rng: np.random.Generator, attrs: dict) -> list[str]:
    """The attribute fields the instruction names: ALWAYS_NAMED + a few more salient ones
    (visible on the target, no 'average' height, no absent accessory; people.salient_fields)."""
    salient = people_mod.salient_fields(_attrs(attrs))
    pool = [f for f in DESCRIBABLE_FIELDS if f in salient and f not in ALWAYS_NAMED]
    k = int(rng.integers(NAMED_MIN, NAMED_MAX + 1)) - len(ALWAYS_NAMED)
    extra = {pool[i] for i in rng.choice(len(pool), size=min(k, len(pool)), replace=False)}
    return [f for f in DESCRIBABLE_FIELDS if f in ALWAYS_NAMED or f in extra]


def differs_in(a: dict, b: dict, fields) -> list[str]:
    """Named fields in which a and b visibly differ (the field can be seen on both)."""
    vis = None
    try:
        vis = people_mod.visible_fields(_attrs(a)) & people_mod.visible_fields(_attrs(b))
    except (ValueError, TypeError, KeyError):
        vis = None   # partial dicts (unit tests): compare the raw values
    return [f for f in fields if a.get(f) != b.get(f) and (vis is None or f in vis)]


def shared_in(a: dict, b: dict, fields) -> list[str]:
    return [f for f in fields if a.get(f) == b.get(f)]


def sample_attribute_dict(rng: np.random.Generator) -> dict:
    return people_mod.sample_attributes(rng).to_dict()


def _valid_attributes(d: dict) -> bool:
    try:
        PersonAttributes.from_dict(d)
    except (ValueError, KeyError, TypeError):
        return False
    return True


def sample_distractor_attributes(rng: np.random.Generator, target: dict, named: list[str],
                                 share: int = 0, tries: int = 200) -> dict:
    """Attributes differing from ``target`` in >= 1 named field, sharing >= ``share`` named fields."""
    for _ in range(tries):
        d = sample_attribute_dict(rng)
        if share:
            n_copy = int(rng.integers(share, len(named)))         # leave >= 1 named field to differ
            for f in rng.choice(named, size=n_copy, replace=False):
                d[str(f)] = target[str(f)]
        if (differs_in(d, target, named) and len(shared_in(d, target, named)) >= share
                and _valid_attributes(d)):
            return d
    raise EpisodeError(f"could not sample a distractor differing in {named} (share {share})")


# --------------------------------------------------------------------------- geometry
def _polyline_points(route, step: float = 0.1) -> np.ndarray:
    """Dense samples (K, 2) along a polyline."""
    pts = np.asarray(route, dtype=float)
    out = [pts[:1]]
    for a, b in zip(pts[:-1], pts[1:]):
        n = max(int(math.ceil(np.linalg.norm(b - a) / step)), 1)
        t = np.linspace(0.0, 1.0, n + 1)[1:, None]
        out.append(a + (b - a) * t)
    return np.vstack(out)


def route_length(route) -> float:
    pts = np.asarray(route, dtype=float)
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()) if len(pts) > 1 else 0.0


def routes_cross(a, b, within: float = ROUTE_CROSS_M) -> bool:
    """True when two routes pass within ``within`` metres of each other."""
    pa, pb = _polyline_points(a), _polyline_points(b)
    d2 = ((pa[:, None, :] - pb[None, :, :]) ** 2).sum(-1)     # (Ka, Kb)
    return bool(d2.min() <= within * within)


def point_along(route, fraction: float) -> tuple[float, float]:
    pts = _polyline_points(route)
    k = int(round(fraction * (len(pts) - 1)))
    return float(pts[k, 0]), float(pts[k, 1])


def target_out_of_view(robot_pose, target_xy, line_of_sight: bool) -> bool:
    """Out of view at step 0: the whole torso outside the HFOV, or no line of sight."""
    d = math.dist(robot_pose[:2], target_xy)
    margin = math.atan2(TORSO_HALF_WIDTH_M, max(d, 1e-6)) + VIEW_MARGIN_RAD
    outside_fov = abs(bearing(robot_pose, target_xy)) > HFOV_RAD / 2 + margin
    return outside_fov or not line_of_sight


def _round(v) -> float:
    return round(float(v), ROUND_DIGITS)


def _route_list(path: np.ndarray) -> list:
    return [[_round(x), _round(y)] for x, y in path]


# --------------------------------------------------------------------------- generation
class _Retry(Exception):
    """This sample violates a constraint; draw again."""


@dataclass
class Scene:
    """An apartment and its planning grid (robot-radius inflated)."""

    seed: int
    apartment: object
    grid: object


def load_scene(scene_seed: int) -> Scene:
    apt = generate_apartment(scene_seed)
    return Scene(scene_seed, apt, apt.occupancy(resolution=GRID_RESOLUTION_M, inflate=ROBOT_RADIUS_M))


def _room_kind(apt, xy) -> str | None:
    room = apt.room_at(float(xy[0]), float(xy[1]))
    return None if room is None else room.kind


def _free_point(rng, scene: Scene, room=None) -> tuple[float, float]:
    return tuple(float(v) for v in scene.grid.random_free_point(rng, room=room))


def _route(scene: Scene, a, b) -> np.ndarray:
    path = scene.grid.shortest_path(a, b)
    if len(path) < 2 or route_length(path) < ROUTE_MIN_LENGTH_M:
        raise _Retry("route too short or unreachable")
    return path


def _target_route(rng, scene: Scene) -> np.ndarray:
    """From a point in one room to a point in another room, along the shortest path."""
    rooms = list(scene.apartment.rooms)
    i = int(rng.integers(len(rooms)))
    start = _free_point(rng, scene, rooms[i])
    others = [r for k, r in enumerate(rooms) if k != i] or rooms
    goal = _free_point(rng, scene, others[int(rng.integers(len(others)))])
    return _route(scene, start, goal)


def _robot_start(rng, scene: Scene, target_xy, los_fn) -> list:
    x, y = _free_point(rng, scene)
    if scene.grid.geodesic_distance((x, y), target_xy) < START_GEODESIC_MIN_M:
        raise _Retry("robot start closer than 3 m (geodesic)")
    yaw = float(rng.uniform(-math.pi, math.pi))
    pose = [x, y, yaw]
    if not target_out_of_view(pose, target_xy, los_fn((x, y), target_xy)):
        raise _Retry("target in view at step 0")
    return [_round(x), _round(y), _round(yaw)]


def _distractor_route(rng, scene: Scene, target_route, robot_xy) -> np.ndarray:
    """A route through a point of the target's route, starting away from the robot."""
    cross = point_along(target_route, float(rng.uniform(0.15, 0.85)))
    start = _free_point(rng, scene)
    if math.dist(start, robot_xy) < PERSON_START_CLEARANCE_M:
        raise _Retry("distractor starts next to the robot")
    end = _free_point(rng, scene)
    first = scene.grid.shortest_path(start, cross)
    second = scene.grid.shortest_path(cross, end)
    if len(first) < 2 or len(second) < 2:
        raise _Retry("distractor route unreachable")
    path = np.vstack([first, second[1:]])
    if route_length(path) < ROUTE_MIN_LENGTH_M or not routes_cross(path, target_route):
        raise _Retry("distractor route too short or does not cross")
    return path


def _person(rng, attrs: dict, route: np.ndarray) -> PersonEntry:
    return PersonEntry(attributes=attrs, route=_route_list(route),
                       speed=_round(rng.uniform(*PERSON_SPEED_RANGE)),
                       pause_seed=int(rng.integers(2**31 - 1)))


def _distractors(rng, scene: Scene, target_attrs, named, target_route, robot_xy) -> list:
    n = int(rng.integers(DISTRACTORS_MIN, DISTRACTORS_MAX + 1))
    hard = int(rng.integers(n)) if n >= HARD_DISTRACTOR_FROM else -1
    out = []
    for k in range(n):
        share = HARD_SHARED_MIN if k == hard else 0
        attrs = sample_distractor_attributes(rng, target_attrs, named, share=share)
        for _ in range(ATTEMPTS_PER_SCENE):
            try:
                route = _distractor_route(rng, scene, target_route, robot_xy)
                break
            except _Retry:
                continue
        else:
            raise _Retry("no crossing distractor route")
        out.append(_person(rng, attrs, route))
    return out


def grid_line_of_sight(scene: Scene):
    """Line of sight at step 0 for generation: blocked only by walls."""
    grid = walls_grid(scene.apartment)
    return lambda a, b: grid.line_of_sight(a, b)


def _sample_episode(rng, split: str, setting: str, index: int, scene: Scene, los_fn) -> EpisodeSpec:
    target_attrs = sample_attribute_dict(rng)
    named = choose_named(rng, target_attrs)
    description = people_mod.describe(people_mod.PersonAttributes.from_dict(target_attrs),
                                      named=set(named))
    t_route = _target_route(rng, scene)
    target_xy = (float(t_route[0][0]), float(t_route[0][1]))
    robot = _robot_start(rng, scene, target_xy, los_fn)
    people = [_person(rng, target_attrs, t_route)]
    if setting == "multi":
        people += _distractors(rng, scene, target_attrs, named, t_route, robot[:2])
    start_room = _room_kind(scene.apartment, target_xy)
    room_named = start_room is not None and rng.random() < instr.ROOM_NAMED_PROBABILITY
    py_rng = random.Random(int(rng.integers(2**31 - 1)))
    text = instr.make_instruction(py_rng, split, description, start_room if room_named else None,
                                  target_attrs.get("gender"))
    return EpisodeSpec(
        episode_id=episode_id(split, setting, index), split=split, setting=setting, index=int(index),
        scene_seed=scene.seed, robot_start=robot, people=people, named_attributes=named,
        description=description, instruction=text, target_room=start_room if room_named else None,
        target_start_room=start_room, seed=int(rng.integers(2**31 - 1)))


def generate_episode(split: str, setting: str, index: int) -> EpisodeSpec:
    """The episode (split, setting, index), deterministically; EpisodeError if impossible."""
    check_split_setting(split, setting)
    if int(index) < 0:
        raise EpisodeError(f"episode index must be >= 0, got {index}")
    rng = np.random.default_rng(episode_seed(split, setting, index))
    for attempt in range(SCENE_ATTEMPTS):
        scene = load_scene(scene_seed_for(split, index, attempt))
        los_fn = grid_line_of_sight(scene)
        for _ in range(ATTEMPTS_PER_SCENE):
            try:
                return _sample_episode(rng, split, setting, index, scene, los_fn)
            except _Retry:
                continue
    raise EpisodeError(f"could not generate {episode_id(split, setting, index)} within "
                       f"{SCENE_ATTEMPTS} scenes x {ATTEMPTS_PER_SCENE} attempts")


def spec_from_id(eid: str) -> EpisodeSpec:
    """The EpisodeSpec named by an id like 'test-single-0042'."""
    split, setting, index = parse_episode_id(eid)
    return generate_episode(split, setting, index)


def episode_list(split: str, setting: str, n: int, start: int = 0) -> list[EpisodeSpec]:
    """Episodes start .. start+n-1 of (split, setting)."""
    if n < 1:
        raise EpisodeError(f"n must be >= 1, got {n}")
    return [generate_episode(split, setting, i) for i in range(start, start + n)]
