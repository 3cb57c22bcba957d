"""The episode spec: ids, ``EpisodeSpec`` and its people, and the JSON-lines files.

    spec = EpisodeSpec.from_json(line)      # EpisodeError names the bad field
    spec.digest()                           # sha256 of the canonical JSON, 16 hex digits

An episode is named SPLIT-SETTING-INDEX (``episode_id``, ``parse_episode_id``) and
fixed by an ``EpisodeSpec``: the scene seed, the robot's start, the people (the
target first) with their attributes, routes, speeds and pause seeds, the
instruction and the world seed.  A spec checks every field's type and range when
it is made, so a spec read from a file either is one the world can take or
raises ``EpisodeError`` naming the field; where the robot and the people stand is
checked against the apartment by ``episodes.validate_episode``.  How specs are
drawn from seeds is ``sampling``.

Plain Python + numpy; no rclpy.
"""
from __future__ import annotations

import hashlib
import json
import math
import numbers
import re
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..world.layout import ROOM_TYPES
from ..world.people import DESCRIBABLE_FIELDS, PersonAttributes

EPISODE_VERSION = 1
SPLITS = ("train", "val", "test")
SETTINGS = ("single", "multi")
PERSON_SPEED_RANGE = (0.6, 1.1)  # m/s, the spec
ROUND_DIGITS = 3               # coordinates stored with mm precision (JSON stays compact)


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


def check_split_setting(split: str, setting: str) -> None:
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
            PersonAttributes.from_dict(self.attributes)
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
        check_split_setting(self.split, self.setting)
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
