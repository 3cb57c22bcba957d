"""People: the attribute space, descriptions, avatars (MjSpec) and walkers.

The paper builds targets from SMPL-X avatars with at least 4859 attribute
combinations; we build avatars from MuJoCo primitives (head, hair, torso + top,
arms, legs + bottom, shoes, hat, glasses, backpack) from the attribute space
below (~5e7 combinations).  Each colour word has one RGB value, so what the
description says is what the camera sees.

Visibility rules (``visible_fields``): a bald head has no hair colour; a hat
hides short hair styles (buzz cut, short, curly, bun) but not long hair or a
ponytail; everything else is always visible.  Skin tone is rendered but never
named in descriptions (our choice: the instructions describe clothes and hair).
"""
from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass, fields

import numpy as np

# ---------------------------------------------------------------------- attribute space
# Value lists, in a fixed order (sampling and indexing depend on it).
ATTRIBUTE_SPACE: dict[str, tuple] = {
    "gender": ("man", "woman"),
    "body_size": ("short", "average", "tall"),
    "skin_tone": ("light", "fair", "medium", "tan", "brown", "dark"),
    "hair_color": ("black", "brown", "blond", "red", "grey"),
    "hair_style": ("bald", "buzz cut", "short", "curly", "long", "ponytail", "bun"),
    "top_type": ("t-shirt", "hoodie", "jacket", "sweater", "shirt", "tank top"),
    "top_color": ("red", "orange", "yellow", "green", "blue", "purple", "pink", "white", "black", "grey"),
    "bottom_type": ("jeans", "trousers", "shorts", "skirt"),
    "bottom_color": ("black", "blue", "grey", "brown", "beige", "white", "green", "red"),
    "hat": (None, "cap", "beanie", "sun hat"),
    "glasses": (False, True),
    "backpack": (False, True),
}
# Fields a description can name, in the order they appear in the phrase.
DESCRIBABLE_FIELDS = ("body_size", "gender", "hair_style", "hair_color", "glasses", "top_color",
                      "top_type", "bottom_color", "bottom_type", "hat", "backpack")
# Hair styles a hat covers completely.
HAIR_UNDER_HAT = frozenset({"buzz cut", "short", "curly", "bun"})

# Colour words -> RGB (0-1), one value each so render and words agree.
COLOR_RGB: dict[str, tuple[float, float, float]] = {
    "red": (0.80, 0.10, 0.10), "orange": (0.95, 0.50, 0.08), "yellow": (0.95, 0.85, 0.15),
    "green": (0.15, 0.60, 0.20), "blue": (0.12, 0.30, 0.80), "purple": (0.50, 0.18, 0.65),
    "pink": (0.96, 0.55, 0.72), "white": (0.95, 0.95, 0.95), "black": (0.07, 0.07, 0.08),
    "grey": (0.50, 0.50, 0.52), "brown": (0.42, 0.26, 0.13), "beige": (0.85, 0.76, 0.58),
    "navy": (0.08, 0.12, 0.35),
}
HAIR_RGB = {"black": (0.05, 0.04, 0.04), "brown": (0.35, 0.2, 0.1), "blond": (0.93, 0.8, 0.45),
            "red": (0.7, 0.25, 0.08), "grey": (0.68, 0.68, 0.68)}
SKIN_RGB = {"light": (0.98, 0.85, 0.75), "fair": (0.93, 0.76, 0.63), "medium": (0.82, 0.62, 0.47),
            "tan": (0.72, 0.52, 0.36), "brown": (0.52, 0.34, 0.22), "dark": (0.32, 0.2, 0.13)}
# Body height (m) per size word; the avatar scales every length with it.
BODY_HEIGHT = {"short": 1.55, "average": 1.70, "tall": 1.86}

# Sampling weights for hair styles per gender (our choice: plausible, all styles possible).
_HAIR_WEIGHTS = {
    "man": {"bald": 0.12, "buzz cut": 0.2, "short": 0.35, "curly": 0.15, "long": 0.08, "ponytail": 0.05, "bun": 0.05},
    "woman": {"bald": 0.02, "buzz cut": 0.04, "short": 0.18, "curly": 0.14, "long": 0.3, "ponytail": 0.18, "bun": 0.14},
}


@dataclass(frozen=True)
class PersonAttributes:
    gender: str
    body_size: str
    skin_tone: str
    hair_color: str
    hair_style: str
    top_type: str
    top_color: str
    bottom_type: str
    bottom_color: str
    hat: str | None
    glasses: bool
    backpack: bool

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            allowed = ATTRIBUTE_SPACE[f.name]
            if v not in allowed:
                raise ValueError(f"PersonAttributes.{f.name}={v!r} is not one of {allowed}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "PersonAttributes":
        missing = [f.name for f in fields(cls) if f.name not in d]
        if missing:
            raise ValueError(f"PersonAttributes.from_dict: missing fields {missing}")
        extra = sorted(set(d) - {f.name for f in fields(cls)})
        if extra:
            raise ValueError(f"PersonAttributes.from_dict: unknown fields {extra}")
        return cls(**{f.name: d[f.name] for f in fields(cls)})

    def replace(self, **changes) -> "PersonAttributes":
        d = self.to_dict()
        d.update(changes)
        return PersonAttributes(**d)


def n_combinations() -> int:
    """Size of the attribute space (all value combinations)."""
    return int(np.prod([len(v) for v in ATTRIBUTE_SPACE.values()]))


def sample_attributes(rng: np.random.Generator, **fixed) -> PersonAttributes:
    """A random person; keyword arguments pin fields (e.g. gender='woman')."""
    unknown = set(fixed) - set(ATTRIBUTE_SPACE)
    if unknown:
        raise ValueError(f"sample_attributes: unknown fields {sorted(unknown)}")
    d = {}
    for name, values in ATTRIBUTE_SPACE.items():
        if name in fixed:
            d[name] = fixed[name]
            continue
        if name == "hair_style":
            w = _HAIR_WEIGHTS[d["gender"]]
            p = np.array([w[v] for v in values])
            d[name] = values[int(rng.choice(len(values), p=p / p.sum()))]
        elif name == "hat":
            d[name] = values[int(rng.choice(len(values), p=[0.6, 0.15, 0.13, 0.12]))]
        elif name in ("glasses", "backpack"):
            d[name] = bool(rng.random() < 0.3)
        elif name == "bottom_type" and d["gender"] == "man":
            d[name] = values[int(rng.choice(len(values), p=[0.4, 0.35, 0.22, 0.03]))]
        else:
            d[name] = values[int(rng.integers(len(values)))]
    return PersonAttributes(**d)


# ---------------------------------------------------------------------- descriptions
def hair_visible(a: PersonAttributes) -> bool:
    if a.hair_style == "bald":
        return False
    return not (a.hat is not None and a.hair_style in HAIR_UNDER_HAT)


def visible_fields(a: PersonAttributes) -> set[str]:
    """Describable fields whose value can be seen on this person."""
    out = set(DESCRIBABLE_FIELDS)
    if not hair_visible(a):
        out.discard("hair_color")
        if a.hair_style != "bald" or a.hat is not None:   # a bald head under a hat is unseen
            out.discard("hair_style")
    return out


def salient_fields(a: PersonAttributes) -> set[str]:
    """The default set named by ``describe``: visible, and worth saying (no 'average'
    height, no absent accessories)."""
    out = visible_fields(a)
    if a.body_size == "average":
        out.discard("body_size")
    for f in ("hat", "glasses", "backpack"):
        if not getattr(a, f):
            out.discard(f)
    return out


def described_values(a: PersonAttributes, named=None) -> dict[str, object]:
    """The field -> value map a description with ``named`` conveys (invisible fields
    dropped).  Two people are told apart by a description iff these maps differ."""
    named = salient_fields(a) if named is None else set(named)
    bad = named - set(DESCRIBABLE_FIELDS)
    if bad:
        raise ValueError(f"describe: cannot name {sorted(bad)}; choose from {DESCRIBABLE_FIELDS}")
    vis = visible_fields(a)
    named = named & vis
    return {f: getattr(a, f) for f in DESCRIBABLE_FIELDS if f in named}


def _hair_phrase(a: PersonAttributes, style: bool, colour: bool) -> str | None:
    c = f"{a.hair_color} " if colour else ""
    if not style:
        return f"{c}hair" if colour else None
    return {
        "buzz cut": f"a {c}buzz cut", "short": f"short {c}hair", "curly": f"curly {c}hair",
        "long": f"long {c}hair", "ponytail": f"a {c}ponytail", "bun": f"a {c}bun",
    }.get(a.hair_style)


def _article(word: str) -> str:
    return "an" if word[:1].lower() in "aeiou" else "a"


def describe(a: PersonAttributes, named=None) -> str:
    """One noun phrase with its article, e.g.
    'the tall woman with a brown ponytail in a red hoodie and black jeans'.

    ``named``: field names to mention (default ``salient_fields(a)``); fields that
    cannot be seen on this person are left out.  Naming an absent accessory says so
    ('without glasses'), so a named difference is always in the words."""
    vals = described_values(a, named)
    head = ["the"]
    if "body_size" in vals:
        head.append({"short": "short", "average": "medium-height", "tall": "tall"}[a.body_size])
    if vals.get("hair_style") == "bald":
        head.append("bald")
    head.append(a.gender if "gender" in vals else "person")
    phrase = " ".join(head)

    withs = []
    hp = _hair_phrase(a, "hair_style" in vals and a.hair_style != "bald", "hair_color" in vals)
    if hp:
        withs.append(hp)
    if vals.get("glasses") is True:
        withs.append("glasses")
    if vals.get("backpack") is True:
        withs.append("a backpack")
    if withs:
        phrase += " with " + (" and ".join(withs) if len(withs) <= 2 else ", ".join(withs[:-1]) + " and " + withs[-1])

    clothes = []
    top = " ".join(x for x in (vals.get("top_color"), vals.get("top_type")) if x)
    if top:
        top = top if "top_type" in vals else f"{top} top"
        clothes.append(f"{_article(top)} {top}")
    bottom = " ".join(x for x in (vals.get("bottom_color"), vals.get("bottom_type")) if x)
    if bottom:
        if "bottom_type" not in vals:
            bottom = f"{bottom} bottoms"
        plural = vals.get("bottom_type", "bottoms") in ("jeans", "trousers", "shorts", "bottoms")
        clothes.append(bottom if plural else f"{_article(bottom)} {bottom}")
    if clothes:
        phrase += " in " + " and ".join(clothes)

    extras = []
    if "hat" in vals:
        extras.append(f"wearing {_article(a.hat)} {a.hat}" if a.hat else "without a hat")
    if vals.get("glasses") is False:
        extras.append("without glasses")
    if vals.get("backpack") is False:
        extras.append("without a backpack")
    if extras:
        phrase += ", " + " and ".join(extras)
    return phrase


def pronoun(a: PersonAttributes) -> str:
    """Object pronoun for instructions ('follow him')."""
    return "him" if a.gender == "man" else "her"


def all_combinations():
    """Iterate the whole attribute space (large: use itertools.islice)."""
    names = list(ATTRIBUTE_SPACE)
    for vals in itertools.product(*ATTRIBUTE_SPACE.values()):
        yield PersonAttributes(**dict(zip(names, vals)))
