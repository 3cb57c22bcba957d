"""People: the attribute space, descriptions, avatars (MjSpec) and walkers.

The paper builds targets from SMPL-X avatars with at least 4859 attribute
combinations; we build avatars from MuJoCo primitives (head, hair, torso + top,
arms, legs + bottom, shoes, hat, glasses, backpack) from the attribute space
(~5e7 combinations).  Each colour word has one RGB value, so what the
description says is what the camera sees.

* ``attributes``  - ``ATTRIBUTE_SPACE``, ``PersonAttributes``, ``sample_attributes``, the
  colours, and what can be seen (``visible_fields``: a hat hides short hair);
* ``description`` - ``describe`` (the noun phrase of an instruction), ``salient_fields``,
  ``described_values``, ``pronoun``;
* ``avatar``      - ``build_avatar`` (MjSpec with a mocap ``root``), ``Avatar``, ``Limb``;
* ``walker``      - ``Walker`` (routes, pauses, stepping aside for the robot),
  ``sidestep_offsets``, ``PeopleForecast``.

Every public name of the four modules is importable from here.  No rclpy.
"""
from __future__ import annotations

from .attributes import (
    ATTRIBUTE_SPACE,
    BODY_HEIGHT,
    COLOR_RGB,
    DESCRIBABLE_FIELDS,
    HAIR_RGB,
    HAIR_UNDER_HAT,
    REF_HEIGHT,
    SKIN_RGB,
    PersonAttributes,
    all_combinations,
    hair_visible,
    n_combinations,
    sample_attributes,
    visible_fields,
)
from .avatar import (
    ANKLE_Z,
    BACKPACK_RGB,
    ELBOW_Z,
    HAT_RGB,
    HEAD_R,
    HEAD_Z,
    HIP_Z,
    KNEE_Z,
    LENS_RGB,
    LIMB_R,
    LONG_SLEEVES,
    PERSON_CONTACT_GAP,
    PERSON_CONTYPE,
    PERSON_GEOM_GROUP,
    SHOE_RGB,
    SHOULDER_Z,
    TORSO_CENTRE_FRACTION,
    TORSO_Z,
    WRIST_Z,
    Avatar,
    Limb,
    build_avatar,
)
from .description import describe, described_values, pronoun, salient_fields
from .walker import (
    AVOID_HALF_ANGLE,
    AVOID_RANGE,
    END_PAUSE,
    PAUSE_DURATION,
    PAUSE_RATE,
    RETURN_SPEED,
    SIDESTEP_MAX,
    SIDESTEP_SPEED,
    SPEED_RANGE,
    STRIDE,
    SWING_AMPLITUDE,
    SWING_FADE,
    TURN_RATE,
    PeopleForecast,
    Walker,
    sidestep_offsets,
)

__all__ = ["ANKLE_Z", "ATTRIBUTE_SPACE", "AVOID_HALF_ANGLE", "AVOID_RANGE", "Avatar", "BACKPACK_RGB", "BODY_HEIGHT",
           "COLOR_RGB", "DESCRIBABLE_FIELDS", "ELBOW_Z", "END_PAUSE", "HAIR_RGB", "HAIR_UNDER_HAT", "HAT_RGB",
           "HEAD_R", "HEAD_Z", "HIP_Z", "KNEE_Z", "LENS_RGB", "LIMB_R", "LONG_SLEEVES", "Limb", "PAUSE_DURATION",
           "PAUSE_RATE", "PERSON_CONTACT_GAP", "PERSON_CONTYPE", "PERSON_GEOM_GROUP", "PeopleForecast",
           "PersonAttributes", "REF_HEIGHT", "RETURN_SPEED", "SHOE_RGB", "SHOULDER_Z", "SIDESTEP_MAX",
           "SIDESTEP_SPEED", "SKIN_RGB", "SPEED_RANGE", "STRIDE", "SWING_AMPLITUDE", "SWING_FADE",
           "TORSO_CENTRE_FRACTION", "TORSO_Z", "TURN_RATE", "WRIST_Z", "Walker", "all_combinations", "build_avatar",
           "describe", "described_values", "hair_visible", "n_combinations", "pronoun", "salient_fields",
           "sample_attributes", "sidestep_offsets", "visible_fields"]
