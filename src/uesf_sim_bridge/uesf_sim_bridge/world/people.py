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


# ---------------------------------------------------------------------- avatars
# Geom group and collision bits of people: rendered (group 2), touched only by the robot
# (contype 2 meets the robot's conaffinity 3; people never collide with walls or each other).
PERSON_GEOM_GROUP = 2
PERSON_CONTYPE = 2
# Robot-person contacts are detected but never pushed apart: a contact is reported while the
# geoms overlap (margin 0), and is active only beyond this depth, i.e. never.  A kinematic
# (mocap) person would otherwise shove the robot sideways, even through a wall.
PERSON_CONTACT_GAP = 10.0   # m
# Proportions of a 1.70 m body (m); everything scales with height / 1.70.
_REF_HEIGHT = 1.70
HIP_Z, KNEE_Z, ANKLE_Z = 0.88, 0.49, 0.09
SHOULDER_Z, ELBOW_Z, WRIST_Z = 1.39, 1.11, 0.84
TORSO_Z = (0.92, 1.44)       # bottom, top of the torso box
HEAD_Z, HEAD_R = 1.59, 0.105
LIMB_R = {"leg": 0.072, "arm": 0.05}
TORSO_CENTRE_FRACTION = 1.18 / _REF_HEIGHT   # torso centre height / body height (facing uses it)
SHOE_RGB = (0.12, 0.12, 0.13)
BACKPACK_RGB = (0.22, 0.27, 0.2)
HAT_RGB = {"cap": (0.1, 0.12, 0.3), "beanie": (0.55, 0.12, 0.15), "sun hat": (0.85, 0.78, 0.55)}
LENS_RGB = (0.05, 0.05, 0.05)
LONG_SLEEVES = frozenset({"hoodie", "jacket", "sweater", "shirt"})


@dataclass
class Limb:
    """A geom that swings about a pivot (hip or shoulder) about the body's lateral axis."""
    geom: str                            # geom name inside the avatar spec
    pivot: tuple[float, float, float]    # in the root (mocap) frame, m
    offset: tuple[float, float, float]   # geom centre minus pivot at rest, m
    sign: float                          # +1 / -1: which half of the gait cycle swings it forward
    kind: str                            # 'arm' | 'leg'


@dataclass
class Avatar:
    spec: "object"                       # mujoco.MjSpec with body 'root' (mocap)
    limbs: list[Limb]
    height: float                        # m
    torso_height: float                  # m above the floor, torso centre


def _capsule_z(body, name, x, y, z0, z1, r, rgb, limbs=None, pivot=None, sign=0.0, kind=""):
    import mujoco
    zc = 0.5 * (z0 + z1)
    half = max(0.5 * abs(z1 - z0) - r, 0.005)
    body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[r, half, 0], pos=[x, y, zc],
                  rgba=[*rgb, 1.0], group=PERSON_GEOM_GROUP, contype=PERSON_CONTYPE, conaffinity=0, condim=1,
                  margin=0.0, gap=PERSON_CONTACT_GAP)
    if limbs is not None:
        limbs.append(Limb(name, pivot, (x - pivot[0], y - pivot[1], zc - pivot[2]), sign, kind))


def _geom(body, name, gtype, pos, size, rgb, quat=None, collide=True):
    g = body.add_geom(name=name, type=gtype, pos=list(pos), size=list(size) + [0] * (3 - len(size)),
                      rgba=[*rgb, 1.0], group=PERSON_GEOM_GROUP,
                      contype=PERSON_CONTYPE if collide else 0, conaffinity=0, condim=1,
                      margin=0.0, gap=PERSON_CONTACT_GAP)
    if quat is not None:
        g.quat = list(quat)
    return g


def build_avatar(a: PersonAttributes) -> Avatar:
    """An avatar of primitives as an MjSpec whose body 'root' is a mocap body standing
    at its origin, facing +x.  Limbs are returned for the walker's swing."""
    import mujoco

    BOX, SPH, CYL, ELL = (mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_SPHERE,
                          mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_ELLIPSOID)
    height = BODY_HEIGHT[a.body_size]
    s = height / _REF_HEIGHT
    skin, top, bottom = SKIN_RGB[a.skin_tone], COLOR_RGB[a.top_color], COLOR_RGB[a.bottom_color]
    hair = HAIR_RGB[a.hair_color]
    spec = mujoco.MjSpec()
    root = spec.worldbody.add_body(name="root", mocap=True)
    limbs: list[Limb] = []
    shoulder_y = (0.17 if a.gender == "woman" else 0.2) * s
    hip_y = 0.095 * s
    # legs (thigh + shin + shoe swing together about the hip)
    for side, sgn in (("l", 1.0), ("r", -1.0)):
        y = sgn * hip_y
        pivot = (0.0, y, HIP_Z * s)
        thigh = skin if a.bottom_type == "skirt" else bottom
        shin = skin if a.bottom_type in ("shorts", "skirt") else bottom
        _capsule_z(root, f"thigh_{side}", 0.0, y, KNEE_Z * s, HIP_Z * s, LIMB_R["leg"] * s, thigh,
                   limbs, pivot, sgn, "leg")
        _capsule_z(root, f"shin_{side}", 0.0, y, ANKLE_Z * s, KNEE_Z * s, 0.85 * LIMB_R["leg"] * s, shin,
                   limbs, pivot, sgn, "leg")
        shoe_pos = (0.04 * s, y, 0.045 * s)
        _geom(root, f"shoe_{side}", BOX, shoe_pos, [0.12 * s, 0.05 * s, 0.045 * s], SHOE_RGB)
        limbs.append(Limb(f"shoe_{side}", pivot, tuple(np.subtract(shoe_pos, pivot)), sgn, "leg"))
    # pelvis / skirt
    if a.bottom_type == "skirt":
        _geom(root, "skirt", CYL, (0.0, 0.0, 0.5 * (0.56 + 0.95) * s), [0.19 * s, 0.5 * (0.95 - 0.56) * s],
              bottom)
    else:
        _geom(root, "pelvis", BOX, (0.0, 0.0, 0.9 * s), [0.1 * s, hip_y + 0.07 * s, 0.07 * s], bottom)
    # torso with the top
    tz0, tz1 = TORSO_Z[0] * s, TORSO_Z[1] * s
    bulk = 1.1 if a.top_type in ("sweater", "hoodie", "jacket") else 1.0
    _geom(root, "torso", BOX, (0.0, 0.0, 0.5 * (tz0 + tz1)),
          [0.11 * s * bulk, shoulder_y * bulk, 0.5 * (tz1 - tz0)], top)
    if a.top_type == "hoodie":
        _geom(root, "hood", ELL, (-0.12 * s, 0.0, 1.45 * s), [0.06 * s, 0.12 * s, 0.07 * s], top)
    elif a.top_type == "jacket":   # open front over a dark shirt, with a collar
        _geom(root, "jacket_inner", BOX, (0.11 * s * bulk + 0.003, 0.0, 0.5 * (tz0 + tz1) + 0.04 * s),
              [0.004, 0.05 * s, 0.5 * (tz1 - tz0) - 0.06 * s], (0.1, 0.1, 0.1), collide=False)
        _geom(root, "collar", BOX, (0.0, 0.0, tz1 + 0.015 * s), [0.1 * s, 0.12 * s, 0.02 * s], top)
    elif a.top_type == "shirt":
        _geom(root, "collar", BOX, (0.02 * s, 0.0, tz1 + 0.01 * s), [0.07 * s, 0.08 * s, 0.02 * s], top)
        _geom(root, "buttons", BOX, (0.11 * s + 0.003, 0.0, 0.5 * (tz0 + tz1)),
              [0.003, 0.008 * s, 0.5 * (tz1 - tz0) - 0.03 * s], tuple(0.6 * np.array(top)), collide=False)
    elif a.top_type == "tank top":
        pass
    # arms (upper + fore + hand swing about the shoulder, opposite to the leg of that side)
    upper = skin if a.top_type == "tank top" else top
    fore = top if a.top_type in LONG_SLEEVES else skin
    for side, sgn in (("l", 1.0), ("r", -1.0)):
        y = sgn * (shoulder_y * bulk + LIMB_R["arm"] * s)
        pivot = (0.0, y, SHOULDER_Z * s)
        _capsule_z(root, f"upperarm_{side}", 0.0, y, ELBOW_Z * s, SHOULDER_Z * s, LIMB_R["arm"] * s, upper,
                   limbs, pivot, -sgn, "arm")
        _capsule_z(root, f"forearm_{side}", 0.0, y, WRIST_Z * s, ELBOW_Z * s, 0.9 * LIMB_R["arm"] * s, fore,
                   limbs, pivot, -sgn, "arm")
        hand = (0.0, y, (WRIST_Z - 0.04) * s)
        _geom(root, f"hand_{side}", SPH, hand, [0.045 * s], skin)
        limbs.append(Limb(f"hand_{side}", pivot, tuple(np.subtract(hand, pivot)), -sgn, "arm"))
    # neck and head
    _capsule_z(root, "neck", 0.0, 0.0, tz1 - 0.02 * s, HEAD_Z * s - 0.06 * s, 0.045 * s, skin)
    hz, hr = HEAD_Z * s, HEAD_R * s
    _geom(root, "head", SPH, (0.0, 0.0, hz), [hr], skin)
    _geom(root, "nose", SPH, (hr * 0.97, 0.0, hz - 0.01 * s), [0.018 * s], skin, collide=False)
    # hair: shells centred behind/above the head so the face stays visible
    hidden = not hair_visible(a)
    if a.hair_style != "bald" and a.hat is None:
        r = {"buzz cut": 1.02, "short": 1.08, "curly": 1.06}.get(a.hair_style, 1.07) * hr
        _geom(root, "hair", SPH, (-0.025 * s, 0.0, hz + 0.02 * s), [r], hair, collide=False)
    if not hidden:
        if a.hair_style == "curly":
            for k, (dx, dy) in enumerate(((0.02, 0.06), (0.02, -0.06), (-0.05, 0.05), (-0.05, -0.05), (0.04, 0.0))):
                _geom(root, f"curl{k}", SPH, (dx * s, dy * s, hz + 0.08 * s), [0.05 * s], hair, collide=False)
        elif a.hair_style == "long":
            _geom(root, "hair_long", BOX, (-0.085 * s, 0.0, hz - 0.12 * s), [0.035 * s, 0.1 * s, 0.15 * s], hair,
                  collide=False)
            for sgn in (1, -1):
                _geom(root, f"hair_side{sgn}", BOX, (-0.02 * s, sgn * 0.095 * s, hz - 0.06 * s),
                      [0.05 * s, 0.02 * s, 0.09 * s], hair, collide=False)
        elif a.hair_style == "ponytail":
            q = np.zeros(4)
            mujoco.mju_axisAngle2Quat(q, np.array([0.0, 1.0, 0.0]), -0.5)
            _geom(root, "ponytail", mujoco.mjtGeom.mjGEOM_CAPSULE, (-0.15 * s, 0.0, hz - 0.07 * s),
                      [0.035 * s, 0.08 * s], hair, quat=q, collide=False)
        elif a.hair_style == "bun":
            _geom(root, "bun", SPH, (-0.07 * s, 0.0, hz + 0.1 * s), [0.055 * s], hair, collide=False)
    if a.hat is not None:
        hat = HAT_RGB[a.hat]
        if a.hat == "cap":
            _geom(root, "hat", ELL, (-0.005, 0.0, hz + 0.03 * s), [1.08 * hr, 1.08 * hr, 0.8 * hr], hat, collide=False)
            _geom(root, "brim", BOX, (hr * 1.05, 0.0, hz + 0.04 * s), [0.06 * s, 0.085 * s, 0.008 * s], hat,
                  collide=False)
        elif a.hat == "beanie":
            _geom(root, "hat", ELL, (-0.01 * s, 0.0, hz + 0.035 * s), [1.1 * hr, 1.1 * hr, 0.95 * hr], hat,
                  collide=False)
        else:
            _geom(root, "hat", CYL, (0.0, 0.0, hz + 0.08 * s), [0.21 * s, 0.006 * s], hat, collide=False)
            _geom(root, "crown", CYL, (-0.005, 0.0, hz + 0.11 * s), [1.02 * hr, 0.04 * s], hat, collide=False)
            _geom(root, "hat_under", SPH, (-0.01 * s, 0.0, hz + 0.03 * s), [1.04 * hr], hat, collide=False)
    if a.glasses:
        _geom(root, "glasses", BOX, (hr * 0.93, 0.0, hz + 0.015 * s), [0.012 * s, 0.075 * s, 0.017 * s], LENS_RGB,
              collide=False)
    if a.backpack:
        _geom(root, "backpack", BOX, (-(0.11 * bulk + 0.07) * s, 0.0, 1.18 * s), [0.07 * s, 0.15 * s, 0.2 * s],
              BACKPACK_RGB)
    return Avatar(spec, limbs, height, TORSO_CENTRE_FRACTION * height)


# ---------------------------------------------------------------------- walking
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
    # the first free choice: the wanted offset, the current one, half of it, none
    out = np.zeros_like(offset)
    todo = np.ones(offset.shape[:-1], dtype=bool)
    for cand in (want, offset, 0.5 * offset):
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

    def __init__(self, route, speed: float, pause_seed: int, replan=None, height: float = _REF_HEIGHT,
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
        self.stride = STRIDE * height / _REF_HEIGHT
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
