"""Seek-and-follow instructions from templates with synonyms.

A *phrasing* is one instruction sentence with the placeholders
``{description}`` (a noun phrase with its article: "the tall woman in a red
hoodie"), ``{room}`` ("kitchen") and ``{pronoun}`` (object pronoun: him, her,
them).  The built-in phrasings are expanded from templates whose verb slots
take synonyms.  There are two disjoint sets:

* TRAIN phrasings: train and val episodes use only these.
* TEST-ONLY phrasings: structures that training never sees; test episodes draw
  from these with probability ``TEST_ONLY_FRACTION``, otherwise from TRAIN.

Phrasings without ``{room}`` are used when the target room is not named (the
spec: the instruction "usually" names it).  A user file holds one phrasing per
line (blank lines and lines starting with ``#`` are skipped); placeholders are
validated and an error names the bad line.

Plain Python; no rclpy.
"""
from __future__ import annotations

import itertools
import random
import string
from dataclasses import dataclass
from pathlib import Path

PLACEHOLDERS = ("description", "room", "pronoun")
REQUIRED_PLACEHOLDERS = ("description",)   # an instruction must say whom to find
PRONOUNS = {"man": "him", "woman": "her"}  # any other / unknown gender -> "them"
DEFAULT_PRONOUN = "them"
TEST_ONLY_FRACTION = 0.5       # share of test episodes that get a never-trained phrasing
ROOM_NAMED_PROBABILITY = 0.85  # the spec: the instruction "usually" names the room

# Synonyms of the verb slots of the templates below.
_SYNONYMS_TRAIN = {
    "find": ("Find", "Locate", "Look for", "Search for"),
    "follow": ("follow", "keep following", "stay with", "walk behind"),
}
_SYNONYMS_TEST = {
    "find": ("Go after", "Go and find", "Try to spot", "Hunt for"),
    "follow": ("tail", "shadow", "keep up with", "trail"),
}

# Templates: {find}/{follow} are synonym slots, the rest are placeholders.
_TEMPLATES_TRAIN_ROOM = (
    "{find} {description} in the {room} and {follow} {pronoun}.",
    "{find} {description}, who is in the {room}, and {follow} {pronoun}.",
    "Go to the {room}, {find_lc} {description} and {follow} {pronoun}.",
)
_TEMPLATES_TRAIN_NOROOM = (
    "{find} {description} and {follow} {pronoun}.",
    "{find} {description}, then {follow} {pronoun}.",
)
_TEMPLATES_TEST_ROOM = (
    "{Description} is somewhere in the {room}; {find_lc} {pronoun} and {follow} {pronoun}.",
    "Head over to the {room}. Once you spot {description}, {follow} {pronoun}.",
    "{Description} is in the {room}. {find} {pronoun} and {follow} {pronoun} around.",
)
_TEMPLATES_TEST_NOROOM = (
    "Somewhere in the apartment is {description}: {find_lc} {pronoun} and {follow} {pronoun}.",
    "Once you spot {description}, {follow} {pronoun} wherever {pronoun} goes.",
)


class InstructionFileError(ValueError):
    """A phrasing file that cannot be used; the message names the file and line."""


def _expand(templates: tuple[str, ...], synonyms: dict[str, tuple[str, ...]]) -> list[str]:
    out = []
    for tpl in templates:
        for find, follow in itertools.product(synonyms["find"], synonyms["follow"]):
            out.append(tpl.replace("{find_lc}", find[0].lower() + find[1:])
                       .replace("{find}", find).replace("{follow}", follow))
    return out


def placeholders_of(phrasing: str) -> set[str]:
    """Names of the ``{...}`` fields in a phrasing; ValueError on malformed braces."""
    names = set()
    for _, name, spec, conv in string.Formatter().parse(phrasing):
        if name is None:
            continue
        if spec or conv:
            raise ValueError(f"placeholder {{{name}}} must not carry a format spec or conversion")
        names.add(name)
    return names


def validate_phrasing(phrasing: str) -> None:
    """Raise ValueError saying what is wrong with a phrasing."""
    try:
        names = placeholders_of(phrasing)
    except ValueError as exc:
        raise ValueError(f"malformed braces ({exc}); write placeholders as "
                         f"{{description}}, {{room}}, {{pronoun}}") from None
    lowered = {n.lower() for n in names}
    unknown = sorted(n for n in names if n.lower() not in PLACEHOLDERS)
    if unknown:
        raise ValueError(f"unknown placeholder(s) {', '.join('{' + u + '}' for u in unknown)}; "
                         f"allowed: {', '.join('{' + p + '}' for p in PLACEHOLDERS)}")
    missing = [p for p in REQUIRED_PLACEHOLDERS if p not in lowered]
    if missing:
        raise ValueError(f"missing placeholder {{{missing[0]}}}: the instruction must describe the target")


@dataclass(frozen=True)
class PhrasingSet:
    """Phrasings split by whether they name the room."""

    with_room: tuple[str, ...]
    without_room: tuple[str, ...]

    def __post_init__(self):
        if not self.with_room and not self.without_room:
            raise ValueError("a PhrasingSet needs at least one phrasing")
        for p in (*self.with_room, *self.without_room):
            validate_phrasing(p)

    @property
    def all(self) -> tuple[str, ...]:
        return self.with_room + self.without_room

    @classmethod
    def from_list(cls, phrasings) -> "PhrasingSet":
        with_room = tuple(p for p in phrasings if "room" in {n.lower() for n in placeholders_of(p)})
        without = tuple(p for p in phrasings if p not in with_room)
        return cls(with_room, without)

    def pick(self, rng: random.Random, room_named: bool) -> str:
        """A phrasing that names the room when asked (falls back to what exists)."""
        pool = self.with_room if room_named else self.without_room
        pool = pool or self.all
        return pool[rng.randrange(len(pool))]


TRAIN_PHRASINGS = PhrasingSet(tuple(_expand(_TEMPLATES_TRAIN_ROOM, _SYNONYMS_TRAIN)),
                              tuple(_expand(_TEMPLATES_TRAIN_NOROOM, _SYNONYMS_TRAIN)))
TEST_ONLY_PHRASINGS = PhrasingSet(tuple(_expand(_TEMPLATES_TEST_ROOM, _SYNONYMS_TEST)),
                                  tuple(_expand(_TEMPLATES_TEST_NOROOM, _SYNONYMS_TEST)))

# Follow-only mode (task-and-metrics.md): the following part of the phrasing only,
# "Follow the man in the grey hoodie."; the follow synonyms capitalised.
FOLLOW_TRAIN_PHRASINGS = tuple(f"{v[0].upper()}{v[1:]} {{description}}." for v in _SYNONYMS_TRAIN["follow"])
FOLLOW_TEST_PHRASINGS = tuple(f"{v[0].upper()}{v[1:]} {{description}}." for v in _SYNONYMS_TEST["follow"])


def make_follow_instruction(rng: random.Random, split: str, description: str) -> str:
    """The follow-only instruction of an episode of ``split`` (test: never-trained verbs
    with probability TEST_ONLY_FRACTION, as for the seek-and-follow phrasings)."""
    if split not in ("train", "val", "test"):
        raise ValueError(f"split must be train, val or test, got {split!r}")
    use_test = split == "test" and rng.random() < TEST_ONLY_FRACTION
    pool = FOLLOW_TEST_PHRASINGS if use_test else FOLLOW_TRAIN_PHRASINGS
    return render(pool[rng.randrange(len(pool))], description, None, DEFAULT_PRONOUN)


def load_phrasings(path: str | Path) -> PhrasingSet:
    """Read a user file: one phrasing per line; '#' comments and blank lines skipped."""
    path = Path(path)
    if not path.is_file():
        raise InstructionFileError(f"{path}: no such instruction file")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InstructionFileError(f"{path}: cannot be read as UTF-8 text ({exc})") from None
    phrasings = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        try:
            validate_phrasing(line)
        except ValueError as exc:
            raise InstructionFileError(f"{path}:{lineno}: {exc}: {line!r}") from None
        phrasings.append(line)
    if not phrasings:
        raise InstructionFileError(f"{path}: no phrasings (one per line, with {{description}})")
    return PhrasingSet.from_list(phrasings)


def pronoun_for(gender: str | None) -> str:
    return PRONOUNS.get(gender or "", DEFAULT_PRONOUN)


def render(phrasing: str, description: str, room: str | None, pronoun: str) -> str:
    """Fill a phrasing; ``{Description}`` etc. capitalise the first letter."""
    if not description.strip():
        raise ValueError("description must not be empty")
    values = {"description": description, "room": room or "apartment", "pronoun": pronoun}
    filled = {}
    for name in placeholders_of(phrasing):
        value = values[name.lower()]
        filled[name] = value[0].upper() + value[1:] if name[0].isupper() else value
    text = phrasing.format(**filled)
    return text[0].upper() + text[1:]


def make_instruction(rng: random.Random, split: str, description: str, room: str | None,
                     gender: str | None, phrasings: PhrasingSet | None = None) -> str:
    """One instruction for an episode of ``split``; ``room=None`` = room not named.

    ``phrasings`` (a user file) overrides the built-in sets.
    """
    if phrasings is None:
        if split not in ("train", "val", "test"):
            raise ValueError(f"split must be train, val or test, got {split!r}")
        use_test = split == "test" and rng.random() < TEST_ONLY_FRACTION
        phrasings = TEST_ONLY_PHRASINGS if use_test else TRAIN_PHRASINGS
    phrasing = phrasings.pick(rng, room_named=room is not None)
    return render(phrasing, description, room, pronoun_for(gender))
