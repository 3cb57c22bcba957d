"""People: attribute space size, visible-only descriptions, serialisation."""
import numpy as np
import pytest

from uesf_sim_bridge.world.people import (
    ATTRIBUTE_SPACE,
    PersonAttributes,
    describe,
    described_values,
    n_combinations,
    pronoun,
    sample_attributes,
    visible_fields,
)

PAPER_COMBINATIONS = 4859   # task-and-metrics.md: at least this many distinct combinations


def _woman(**kw):
    base = dict(gender="woman", body_size="tall", skin_tone="medium", hair_color="brown",
                hair_style="ponytail", top_type="hoodie", top_color="red", bottom_type="jeans",
                bottom_color="black", hat=None, glasses=False, backpack=False)
    base.update(kw)
    return PersonAttributes(**base)


def test_attribute_space_is_large_enough():
    assert n_combinations() >= PAPER_COMBINATIONS
    # and distinct people get distinct full descriptions often enough
    rng = np.random.default_rng(0)
    descs = {describe(sample_attributes(rng)) for _ in range(20000)}
    assert len(descs) >= PAPER_COMBINATIONS


def test_describe_example_and_pronoun():
    a = _woman()
    assert describe(a) == "the tall woman with a brown ponytail in a red hoodie and black jeans"
    assert pronoun(a) == "her" and pronoun(a.replace(gender="man")) == "him"


def test_describe_names_only_visible_attributes():
    capped = _woman(hair_style="short", hat="cap")
    d = describe(capped, named=set(visible_fields(capped)) | {"hair_color", "hair_style"})
    assert "brown" not in d and "hair" not in d and "cap" in d
    assert "hair_color" not in described_values(capped, {"hair_color"})
    # long hair shows under a hat
    long_cap = _woman(hair_style="long", hat="beanie")
    assert "long brown hair" in describe(long_cap) and "beanie" in describe(long_cap)
    bald = _woman(gender="man", hair_style="bald")
    assert "bald man" in describe(bald) and "brown" not in describe(bald)
    # skin tone is never named
    for tone in ATTRIBUTE_SPACE["skin_tone"]:
        assert tone not in describe(_woman(skin_tone=tone, hair_color="black", top_color="blue",
                                           bottom_color="grey"))


def test_named_subset_and_absent_accessories():
    a = _woman(glasses=True, backpack=True)
    d = describe(a, named={"gender", "top_color", "top_type"})
    assert d == "the woman in a red hoodie"
    assert "glasses" in describe(a) and "backpack" in describe(a)
    assert "without glasses" in describe(_woman(), named={"gender", "glasses"})
    with pytest.raises(ValueError):
        describe(a, named={"skin_tone"})


def test_serialisation_and_validation():
    rng = np.random.default_rng(3)
    for _ in range(50):
        a = sample_attributes(rng)
        assert PersonAttributes.from_dict(a.to_dict()) == a
    with pytest.raises(ValueError, match="top_color"):
        _woman(top_color="turquoise")
    assert sample_attributes(rng, gender="man", hat="cap").hat == "cap"


def test_every_attribute_value_builds_and_hair_shows_only_when_visible():
    import mujoco

    from uesf_sim_bridge.world.people import HAIR_RGB, build_avatar, hair_visible
    people = []
    n = max(len(v) for v in ATTRIBUTE_SPACE.values())
    for k in range(n):     # person k takes the k-th value of every field (wrapping)
        people.append(PersonAttributes(**{f: vals[k % len(vals)] for f, vals in ATTRIBUTE_SPACE.items()}))
    people += [_woman(hair_style=s, hat=h) for s in ATTRIBUTE_SPACE["hair_style"] for h in ATTRIBUTE_SPACE["hat"]]
    for a in people:
        av = build_avatar(a)
        m = av.spec.compile()
        hair = np.array([*HAIR_RGB[a.hair_color], 1.0])
        hair_geoms = [i for i in range(m.ngeom) if np.allclose(m.geom_rgba[i], hair)]
        assert bool(hair_geoms) == hair_visible(a), (a.hair_style, a.hat)
        heights = m.geom_pos[:, 2] + m.geom_rbound
        assert abs(heights.max() - av.height) < 0.2 * av.height
        assert {limb.kind for limb in av.limbs} == {"arm", "leg"}
        assert m.nmocap == 1 and mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "root") == 1
