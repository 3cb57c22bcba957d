"""UESF episodes: the task's episode API, and building and checking an episode's world.

    spec = generate_episode("test", "multi", 42)        # -> EpisodeSpec "test-multi-0042"
    world = build_world(spec, image_size=(128, 128))

The episode code is three modules, each depending only on those before it:

* ``spec``     - ids, ``EpisodeSpec`` and ``PersonEntry`` (every field checked when made),
  the JSON-lines files and ``list_digest``;
* ``sampling`` - ``generate_episode``, ``episode_list``, ``spec_from_id``: every episode drawn
  from its (split, setting, index) seed, and the constraints of the spec it meets;
* ``episodes`` - this module: the world of a spec (``build_world``), ``check_episode`` (the
  spec's constraints against a spec and its world), ``validate_episode`` (a spec from a file
  against its apartment) and the published test manifest.

This module also re-exports the public names of ``spec`` and ``sampling``: the rest of
the code and the docs use ``episodes.X`` for the episode API as a whole.

Plain Python + numpy; no rclpy.
"""
from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np

from ..world.layout import generate_apartment
from ..world.people import PersonAttributes
from ..world.world import PersonSpec, World
from .metrics import observe
from .sampling import (
    ATTEMPTS_PER_SCENE,
    DISTRACTORS_MAX,
    DISTRACTORS_MIN,
    HARD_DISTRACTOR_FROM,
    HARD_SHARED_MIN,
    HFOV_RAD,
    NAMED_MAX,
    NAMED_MIN,
    PERSON_START_CLEARANCE_M,
    ROUTE_CROSS_M,
    ROUTE_MIN_LENGTH_M,
    SCENE_ATTEMPTS,
    SCENE_SEEDS,
    START_GEODESIC_MIN_M,
    TORSO_HALF_WIDTH_M,
    VIEW_MARGIN_RAD,
    choose_named,
    differs_in,
    episode_list,
    episode_seed,
    generate_episode,
    load_scene,
    point_along,
    route_length,
    routes_cross,
    sample_attribute_dict,
    sample_distractor_attributes,
    scene_seed_for,
    shared_in,
    spec_from_id,
    split_of_scene,
    target_out_of_view,
)
from .spec import (
    EPISODE_ID_RE,
    EPISODE_VERSION,
    PERSON_SPEED_RANGE,
    ROUND_DIGITS,
    SEED_LIMIT,
    SETTINGS,
    SPLITS,
    EpisodeError,
    EpisodeSpec,
    PersonEntry,
    episode_id,
    is_episode_id,
    list_digest,
    parse_episode_id,
    read_jsonl,
    write_jsonl,
)

__all__ = [
    # spec
    "EPISODE_ID_RE", "EPISODE_VERSION", "PERSON_SPEED_RANGE", "ROUND_DIGITS", "SEED_LIMIT", "SETTINGS",
    "SPLITS", "EpisodeError", "EpisodeSpec", "PersonEntry", "episode_id", "is_episode_id", "list_digest",
    "parse_episode_id", "read_jsonl", "write_jsonl",
    # sampling
    "ATTEMPTS_PER_SCENE", "DISTRACTORS_MAX", "DISTRACTORS_MIN", "HARD_DISTRACTOR_FROM", "HARD_SHARED_MIN",
    "HFOV_RAD", "NAMED_MAX", "NAMED_MIN", "PERSON_START_CLEARANCE_M", "ROUTE_CROSS_M", "ROUTE_MIN_LENGTH_M",
    "SCENE_ATTEMPTS", "SCENE_SEEDS", "START_GEODESIC_MIN_M", "TORSO_HALF_WIDTH_M", "VIEW_MARGIN_RAD",
    "choose_named", "differs_in", "episode_list", "episode_seed", "generate_episode", "point_along",
    "route_length", "routes_cross", "sample_attribute_dict", "sample_distractor_attributes",
    "scene_seed_for", "shared_in", "spec_from_id", "split_of_scene", "target_out_of_view",
    # this module
    "DATA_DIR", "MANIFEST_PATH", "PUBLISHED_N", "build_world", "check_episode", "load_manifest",
    "person_specs", "publish_manifest", "validate_episode",
]

DATA_DIR = Path(__file__).resolve().parents[1] / "data"   # uesf_sim_bridge/data
MANIFEST_PATH = DATA_DIR / "test_manifest.json"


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
    scene = load_scene(spec.scene_seed)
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


# --------------------------------------------------------------------------- the published manifest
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
