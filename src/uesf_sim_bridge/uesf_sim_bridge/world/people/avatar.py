"""Avatars: a person's attributes as a MuJoCo body of primitives (MjSpec).

The paper builds targets from SMPL-X avatars; we build them from primitives
(head, hair, torso + top, arms, legs + bottom, shoes, hat, glasses, backpack).
``build_avatar(a)`` returns the spec with a mocap body ``root`` and the limbs
the walker swings (``Limb``: pivot, offset, sign).  ``mujoco`` is imported by the
builders, not at module level: this package is imported before world.py and
robot.py (task/spec.py imports it first), and they choose MUJOCO_GL, which
must be set before mujoco is first imported.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .attributes import BODY_HEIGHT, COLOR_RGB, HAIR_RGB, REF_HEIGHT, SKIN_RGB, PersonAttributes, hair_visible

# Geom group and collision bits of people: rendered (group 2), touched only by the robot
# (contype 2 meets the robot's conaffinity 3; people never collide with walls or each other).
PERSON_GEOM_GROUP = 2
PERSON_CONTYPE = 2
# Robot-person contacts are detected but never pushed apart: a contact is reported while the
# geoms overlap (margin 0), and is active only beyond this depth, i.e. never.  A kinematic
# (mocap) person would otherwise shove the robot sideways, even through a wall.
PERSON_CONTACT_GAP = 10.0   # m
# Proportions of a REF_HEIGHT (1.70 m) body (m); everything scales with height / REF_HEIGHT.
HIP_Z, KNEE_Z, ANKLE_Z = 0.88, 0.49, 0.09
SHOULDER_Z, ELBOW_Z, WRIST_Z = 1.39, 1.11, 0.84
TORSO_Z = (0.92, 1.44)       # bottom, top of the torso box
HEAD_Z, HEAD_R = 1.59, 0.105
LIMB_R = {"leg": 0.072, "arm": 0.05}
TORSO_CENTRE_FRACTION = 1.18 / REF_HEIGHT   # torso centre height / body height (facing uses it)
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
    s = height / REF_HEIGHT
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
