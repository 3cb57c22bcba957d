"""The attribute space of people, its sampling and what of it can be seen.

``ATTRIBUTE_SPACE`` lists every field's values in a fixed order (sampling and
indexing depend on it); each colour word has one RGB value (``COLOR_RGB``,
``HAIR_RGB``, ``SKIN_RGB``), so what a description says is what the camera sees.

Visibility rules (``visible_fields``): a bald head has no hair colour; a hat
hides short hair styles (buzz cut, short, curly, bun) but not long hair or a
ponytail; everything else is always visible.
"""
from __future__ import annotations

import itertools
from dataclasses import asdict, dataclass, fields

import numpy as np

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
# m: the height the avatar's proportions (avatar.py) and the walker's STRIDE are given for.
REF_HEIGHT = 1.70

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


def all_combinations():
    """Iterate the whole attribute space (large: use itertools.islice)."""
    names = list(ATTRIBUTE_SPACE)
    for vals in itertools.product(*ATTRIBUTE_SPACE.values()):
        yield PersonAttributes(**dict(zip(names, vals)))


# ---------------------------------------------------------------------- visibility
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
