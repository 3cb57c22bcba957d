"""UESF episodes: deterministic generation from seeds, JSON specs, checks, world building.

    spec = generate_episode("test", "multi", 42)        # -> EpisodeSpec "test-multi-0042"
    world = build_world(spec, image_size=(128, 128))

An episode is fixed by (split, setting, index): every random choice comes from
one numpy Generator seeded from those three, so a list "test single 0..499"
names exactly the same episodes on every machine (given EPISODE_VERSION and the
same world code; the published manifest under data/ holds a hash per episode to
catch drift).  Train, val and test draw scenes from disjoint seed ranges
(the paper's 543 / 77 / 157 scene split).

Checked constraints (task-and-metrics.md):
- the target is NOT in view at step 0: outside the 90 deg HFOV (with a margin
  for the torso's width) or no line of sight from the camera;
- geodesic start distance robot -> target >= 3 m on the robot-inflated grid;
- multi-person: 2-7 distractors, each differing from the target in >= 1 named
  attribute; with >= 3 distractors, one shares >= 2 named attributes; every
  distractor route crosses (passes within ROUTE_CROSS_M of) the target's route.

Plain Python + numpy; no rclpy.
"""
from __future__ import annotations

import functools
import hashlib
import json
import math
import numbers
import random
import re
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..world import people as people_mod
from ..world.layout import ROOM_TYPES, generate_apartment, walls_grid
from ..world.people import DESCRIBABLE_FIELDS, PersonAttributes
from ..world.world import PersonSpec, World
from . import instructions as instr
from .metrics import GRID_RESOLUTION_M, ROBOT_RADIUS_M, bearing, observe

EPISODE_VERSION = 1
SPLITS = ("train", "val", "test")
SETTINGS = ("single", "multi")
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
PERSON_SPEED_RANGE = (0.6, 1.1)  # m/s, the spec
PERSON_START_CLEARANCE_M = 1.5   # no person starts this close to the robot
ROUTE_MIN_LENGTH_M = 4.0       # a route shorter than this is resampled
NAMED_MIN, NAMED_MAX = 3, 5    # attributes an instruction names
ATTEMPTS_PER_SCENE = 40        # sampling attempts before moving to the next scene seed
SCENE_ATTEMPTS = 10            # scenes tried per episode index
ROUND_DIGITS = 3               # coordinates stored with mm precision (JSON stays compact)
DATA_DIR = Path(__file__).resolve().parents[1] / "data"   # uesf_sim_bridge/data
MANIFEST_PATH = DATA_DIR / "test_manifest.json"

_SPLIT_CODES = {"train": 1, "val": 2, "test": 3}
_SETTING_CODES = {"single": 1, "multi": 2}


class EpisodeError(ValueError):
    """A malformed episode spec or an episode id that does not exist."""


def episode_id(split: str, setting: str, index: int) -> str:
    return f"{split}-{setting}-{index:04d}"


# The id grammar: SPLIT-SETTING-INDEX with an ASCII index of at least 4 digits.
# An id matching it is also a safe file name (no separator, no dot, no space).
EPISODE_ID_RE = re.compile(rf"({'|'.join(SPLITS)})-({'|'.join(SETTINGS)})-([0-9]{{4,}})")


def is_episode_id(eid) -> bool:
    return isinstance(eid, str) and EPISODE_ID_RE.fullmatch(eid) is not None


def parse_episode_id(eid: str) -> tuple[str, str, int]:
    """'test-single-0042' -> ('test', 'single', 42); EpisodeError otherwise."""
    m = EPISODE_ID_RE.fullmatch(eid) if isinstance(eid, str) else None
    if m is None:
        raise EpisodeError(f"bad episode id {eid!r}: expected SPLIT-SETTING-INDEX, e.g. test-single-0042 "
                           f"(splits {', '.join(SPLITS)}; settings {', '.join(SETTINGS)})")
    return m.group(1), m.group(2), int(m.group(3))


def _check_split_setting(split: str, setting: str) -> None:
    if split not in SPLITS:
        raise EpisodeError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
    if setting not in SETTINGS:
        raise EpisodeError(f"setting must be one of {', '.join(SETTINGS)}, got {setting!r}")


# Seeds and indices are non-negative integers below this (numpy and MuJoCo accept them).
SEED_LIMIT = 2**63


def _finite(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_)) and math.isfinite(v)


def _show(v) -> str:
    """A short JSON rendering of a bad value for an error message."""
    try:
        text = json.dumps(v)
    except (TypeError, ValueError):
        text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def _check_seed(name: str, v) -> None:
    if not (isinstance(v, numbers.Integral) and not isinstance(v, (bool, np.bool_))
            and 0 <= v < SEED_LIMIT):
        raise EpisodeError(f"{name} must be an integer in 0..2^63-1, got {_show(v)}")


@dataclass
class PersonEntry:
    """One person of an episode: attributes (PersonAttributes.to_dict()), route, speed, pauses."""

    attributes: dict
    route: list
    speed: float
    pause_seed: int

    def __post_init__(self):
        if not isinstance(self.attributes, dict):
            raise EpisodeError(f"attributes must be an object, got {_show(self.attributes)}")
        try:
            _attrs(self.attributes)
        except (ValueError, TypeError, KeyError) as exc:
            raise EpisodeError(f"attributes: {str(exc).removeprefix('PersonAttributes.from_dict: ')}") \
                from None
        if not isinstance(self.route, (list, tuple)) or len(self.route) < 2:
            raise EpisodeError(f"route must be a list of at least 2 [x, y] points, got {_show(self.route)}")
        for k, pt in enumerate(self.route):
            if not (isinstance(pt, (list, tuple)) and len(pt) == 2 and all(map(_finite, pt))):
                raise EpisodeError(f"route point {k} must be [x, y] with finite numbers, got {_show(pt)}")
        self.route = [[float(x), float(y)] for x, y in self.route]
        if not (_finite(self.speed)
                and PERSON_SPEED_RANGE[0] - 1e-9 <= float(self.speed) <= PERSON_SPEED_RANGE[1] + 1e-9):
            raise EpisodeError(f"speed {_show(self.speed)} outside {PERSON_SPEED_RANGE} m/s")
        _check_seed("pause_seed", self.pause_seed)


@dataclass
class EpisodeSpec:
    """Everything that fixes one episode; JSON round-trips exactly."""

    episode_id: str
    split: str
    setting: str
    index: int
    scene_seed: int
    robot_start: list                 # [x, y, yaw]
    people: list                      # [PersonEntry]; index 0 = the target
    named_attributes: list            # attribute fields the instruction names
    description: str                  # the target's noun phrase ("the tall woman in ...")
    instruction: str
    target_room: str | None           # room kind named in the instruction; None = not named
    target_start_room: str | None     # room kind the target actually starts in
    seed: int                         # world seed (pauses, new routes after the first)
    version: int = EPISODE_VERSION

    def __post_init__(self):
        """Every field's type and range (the line and field are named in the error).

        Where the robot and the people stand is checked against the apartment
        by validate_episode (it generates the scene).
        """
        if not is_episode_id(self.episode_id):
            raise EpisodeError(f"episode_id {_show(self.episode_id)} is not SPLIT-SETTING-INDEX, "
                               "e.g. test-single-0042")
        _check_split_setting(self.split, self.setting)
        if not isinstance(self.version, int) or self.version != EPISODE_VERSION:
            raise EpisodeError(f"episode spec version {self.version} but this code reads version "
                               f"{EPISODE_VERSION}: regenerate the episode list with make_episodes")
        for name in ("index", "scene_seed", "seed"):
            _check_seed(name, getattr(self, name))
        if not isinstance(self.people, (list, tuple)) or not self.people:
            raise EpisodeError("people must be a non-empty list (the target first)")
        people = []
        for k, p in enumerate(self.people):
            try:
                if isinstance(p, PersonEntry):
                    people.append(p)
                elif isinstance(p, dict):
                    unknown = sorted(set(p) - set(PersonEntry.__dataclass_fields__))
                    missing = sorted(set(PersonEntry.__dataclass_fields__) - set(p))
                    if unknown or missing:
                        raise EpisodeError(f"fields: unknown {unknown}, missing {missing}")
                    people.append(PersonEntry(**p))
                else:
                    raise EpisodeError(f"must be an object, got {_show(p)}")
            except EpisodeError as exc:
                raise EpisodeError(f"people[{k}] {exc}") from None
        self.people = people
        if not (isinstance(self.robot_start, (list, tuple)) and len(self.robot_start) == 3
                and all(map(_finite, self.robot_start))):
            raise EpisodeError(f"robot_start must be [x, y, yaw] with finite numbers, got "
                               f"{_show(self.robot_start)}")
        self.robot_start = [float(v) for v in self.robot_start]
        if not (isinstance(self.named_attributes, (list, tuple))
                and all(a in DESCRIBABLE_FIELDS for a in self.named_attributes)):
            raise EpisodeError(f"named_attributes {_show(self.named_attributes)} must list fields of "
                               f"{', '.join(DESCRIBABLE_FIELDS)}")
        for name in ("description", "instruction"):
            value = getattr(self, name)
            if not isinstance(value, str) or not value.strip():
                raise EpisodeError(f"{name} must be a non-empty string, got {_show(value)}")
        for name in ("target_room", "target_start_room"):
            value = getattr(self, name)
            if value is not None and value not in ROOM_TYPES:
                raise EpisodeError(f"{name} {_show(value)} is not null or one of {', '.join(ROOM_TYPES)}")

    @property
    def n_distractors(self) -> int:
        return len(self.people) - 1

    def to_dict(self) -> dict:
        d = asdict(self)
        return {"version": d.pop("version"), **d}

    def to_json(self, indent: int | None = None) -> str:
        return json.dumps(self.to_dict(), indent=indent, sort_keys=False)

    @classmethod
    def from_dict(cls, d: dict) -> "EpisodeSpec":
        if not isinstance(d, dict):
            raise EpisodeError(f"an episode spec must be a JSON object, got {type(d).__name__}")
        known = set(cls.__dataclass_fields__)
        missing = sorted(k for k in known - set(d) if k != "version")
        if missing:
            raise EpisodeError(f"episode spec misses field(s) {', '.join(missing)}")
        if "version" not in d:
            raise EpisodeError("episode spec has no 'version': regenerate it with make_episodes")
        unknown = sorted(set(d) - known)
        if unknown:
            raise EpisodeError(f"episode spec has unknown field(s) {', '.join(unknown)}")
        return cls(**d)

    @classmethod
    def from_json(cls, s: str) -> "EpisodeSpec":
        try:
            d = json.loads(s)
        except json.JSONDecodeError as exc:
            raise EpisodeError(f"episode spec is not valid JSON: {exc}") from None
        return cls.from_dict(d)

    def digest(self) -> str:
        """Short content hash (sha256 of the canonical JSON)."""
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()[:16]

    def with_instruction(self, text: str) -> "EpisodeSpec":
        d = self.to_dict()
        d["instruction"] = text
        return EpisodeSpec.from_dict(d)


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
class _Scene:
    """An apartment and its planning grid (robot-radius inflated)."""

    seed: int
    apartment: object
    grid: object


def _load_scene(scene_seed: int) -> _Scene:
    apt = generate_apartment(scene_seed)
    return _Scene(scene_seed, apt, apt.occupancy(resolution=GRID_RESOLUTION_M, inflate=ROBOT_RADIUS_M))


def _room_kind(apt, xy) -> str | None:
    room = apt.room_at(float(xy[0]), float(xy[1]))
    return None if room is None else room.kind


def _free_point(rng, scene: _Scene, room=None) -> tuple[float, float]:
    return tuple(float(v) for v in scene.grid.random_free_point(rng, room=room))


def _route(scene: _Scene, a, b) -> np.ndarray:
    path = scene.grid.shortest_path(a, b)
    if len(path) < 2 or route_length(path) < ROUTE_MIN_LENGTH_M:
        raise _Retry("route too short or unreachable")
    return path


def _target_route(rng, scene: _Scene) -> np.ndarray:
    """From a point in one room to a point in another room, along the shortest path."""
    rooms = list(scene.apartment.rooms)
    i = int(rng.integers(len(rooms)))
    start = _free_point(rng, scene, rooms[i])
    others = [r for k, r in enumerate(rooms) if k != i] or rooms
    goal = _free_point(rng, scene, others[int(rng.integers(len(others)))])
    return _route(scene, start, goal)


def _robot_start(rng, scene: _Scene, target_xy, los_fn) -> list:
    x, y = _free_point(rng, scene)
    if scene.grid.geodesic_distance((x, y), target_xy) < START_GEODESIC_MIN_M:
        raise _Retry("robot start closer than 3 m (geodesic)")
    yaw = float(rng.uniform(-math.pi, math.pi))
    pose = [x, y, yaw]
    if not target_out_of_view(pose, target_xy, los_fn((x, y), target_xy)):
        raise _Retry("target in view at step 0")
    return [_round(x), _round(y), _round(yaw)]


def _distractor_route(rng, scene: _Scene, target_route, robot_xy) -> np.ndarray:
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


def _distractors(rng, scene: _Scene, target_attrs, named, target_route, robot_xy) -> list:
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


def _grid_line_of_sight(scene: _Scene):
    """Line of sight at step 0 for generation: blocked only by walls."""
    grid = walls_grid(scene.apartment)
    return lambda a, b: grid.line_of_sight(a, b)


def _sample_episode(rng, split: str, setting: str, index: int, scene: _Scene, los_fn) -> EpisodeSpec:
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
    _check_split_setting(split, setting)
    if int(index) < 0:
        raise EpisodeError(f"episode index must be >= 0, got {index}")
    rng = np.random.default_rng(episode_seed(split, setting, index))
    for attempt in range(SCENE_ATTEMPTS):
        scene = _load_scene(scene_seed_for(split, index, attempt))
        los_fn = _grid_line_of_sight(scene)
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


# --------------------------------------------------------------------------- world and checks
def person_specs(spec: EpisodeSpec) -> list:
    """The episode's people as world.PersonSpec (target first)."""
    return [PersonSpec(attributes=PersonAttributes.from_dict(p.attributes),
                       route=[tuple(pt) for pt in p.route], speed=float(p.speed),
                       pause_seed=int(p.pause_seed)) for p in spec.people]


def build_world(spec: EpisodeSpec, image_size: tuple[int, int] = (128, 128)):
    """The MuJoCo World of an episode (compiled once)."""
    apt = generate_apartment(spec.scene_seed)
    return World(apt, person_specs(spec), robot_start=tuple(spec.robot_start),
                 image_size=tuple(image_size), seed=spec.seed)


def check_episode(spec: EpisodeSpec, world=None) -> list[str]:
    """Every spec constraint this episode violates (empty = fine); uses the real world's LOS."""
    problems = []
    scene = _load_scene(spec.scene_seed)
    if split_of_scene(spec.scene_seed) != spec.split:
        problems.append(f"scene seed {spec.scene_seed} is not in the {spec.split} range")
    target = spec.people[0]
    t_xy = tuple(target.route[0])
    if scene.grid.geodesic_distance(spec.robot_start[:2], t_xy) < START_GEODESIC_MIN_M:
        problems.append("geodesic start distance < 3 m")
    if world is not None:
        torso = np.asarray(world.torso_points(), dtype=float)[0]
        obs = observe(world)
        if not target_out_of_view(world.robot_pose(), torso[:2], obs.line_of_sight):
            problems.append("target in view at step 0")
    if spec.setting == "single" and spec.n_distractors != 0:
        problems.append("single-person episode with distractors")
    if spec.setting == "multi":
        problems += _check_distractors(spec)
    return problems


def _check_distractors(spec: EpisodeSpec) -> list[str]:
    problems = []
    n = spec.n_distractors
    if not DISTRACTORS_MIN <= n <= DISTRACTORS_MAX:
        problems.append(f"{n} distractors, need {DISTRACTORS_MIN}-{DISTRACTORS_MAX}")
    t = spec.people[0]
    named = spec.named_attributes
    shared = []
    for k, p in enumerate(spec.people[1:], start=1):
        if not differs_in(p.attributes, t.attributes, named):
            problems.append(f"distractor {k} matches the target on every named attribute")
        if not routes_cross(p.route, t.route):
            problems.append(f"distractor {k} route does not cross the target's")
        shared.append(len(shared_in(p.attributes, t.attributes, named)))
    if n >= HARD_DISTRACTOR_FROM and max(shared, default=0) < HARD_SHARED_MIN:
        problems.append(f"no distractor shares >= {HARD_SHARED_MIN} named attributes")
    return problems


def validate_episode(spec: EpisodeSpec) -> None:
    """EpisodeError unless the episode can be built and run: its scene generates, the robot and
    every person start inside a room of it and every route point lies within the apartment,
    and the world's people build from the spec.  Everything else is checked by EpisodeSpec."""
    try:
        apartment = _apartment(spec.scene_seed)
    except Exception as exc:  # generation raises assorted errors on a seed it cannot use
        raise EpisodeError(f"scene_seed {spec.scene_seed}: no apartment ({type(exc).__name__}: "
                           f"{exc})") from None
    x0, y0, x1, y1 = apartment.bounds
    rx, ry, _ = spec.robot_start
    if apartment.room_at(rx, ry) is None:
        raise EpisodeError(f"robot_start ({rx:g}, {ry:g}) is not inside a room of scene "
                           f"{spec.scene_seed} (the apartment spans x {x0:.1f}..{x1:.1f}, "
                           f"y {y0:.1f}..{y1:.1f} m)")
    for k, person in enumerate(spec.people):
        px, py = person.route[0]
        if apartment.room_at(px, py) is None:
            raise EpisodeError(f"people[{k}] starts at ({px:g}, {py:g}), not inside a room of "
                               f"scene {spec.scene_seed}")
        for j, (qx, qy) in enumerate(person.route):
            if not (x0 <= qx <= x1 and y0 <= qy <= y1):
                raise EpisodeError(f"people[{k}] route point {j} ({qx:g}, {qy:g}) is outside the "
                                   f"apartment (x {x0:.1f}..{x1:.1f}, y {y0:.1f}..{y1:.1f} m)")
    try:
        person_specs(spec)
    except (ValueError, TypeError) as exc:
        raise EpisodeError(f"people do not build: {exc}") from None


@functools.lru_cache(maxsize=256)
def _apartment(scene_seed: int):
    return generate_apartment(scene_seed)


# --------------------------------------------------------------------------- files
def write_jsonl(specs, path: str | Path) -> None:
    Path(path).write_text("".join(s.to_json() + "\n" for s in specs), encoding="utf-8")


def read_jsonl(path: str | Path) -> list[EpisodeSpec]:
    out = []
    for lineno, line in enumerate(Path(path).read_text(encoding="utf-8").splitlines(), start=1):
        if line.strip():
            try:
                out.append(EpisodeSpec.from_json(line))
            except EpisodeError as exc:
                raise EpisodeError(f"{path}:{lineno}: {exc}") from None
    return out


def list_digest(specs) -> str:
    """Hash of an ordered episode list (sha256 over the per-episode digests)."""
    h = hashlib.sha256()
    for s in specs:
        h.update(f"{s.episode_id}:{s.digest()}\n".encode())
    return h.hexdigest()[:16]


PUBLISHED_N = 500    # the published test list: test-single-0000..0499 and test-multi-0000..0499


def load_manifest(path: Path = MANIFEST_PATH) -> dict:
    """The published test list: {version, n, lists: {setting: {digest, episodes: {id: digest}}}}."""
    if not path.is_file():
        raise EpisodeError(f"no published episode manifest at {path}")
    return json.loads(path.read_text(encoding="utf-8"))


def publish_manifest(n: int = PUBLISHED_N, path: Path = MANIFEST_PATH, progress: bool = True) -> dict:
    """Generate the fixed test lists and write their per-episode digests to ``path``."""
    from tqdm import tqdm
    lists = {}
    for setting in SETTINGS:
        specs = [generate_episode("test", setting, i)
                 for i in tqdm(range(n), desc=f"test/{setting}", disable=not progress)]
        lists[setting] = {"digest": list_digest(specs),
                          "episodes": {s.episode_id: s.digest() for s in specs}}
    manifest = {"version": EPISODE_VERSION, "split": "test", "n": n, "lists": lists}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    return manifest
