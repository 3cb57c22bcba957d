"""Instruction templates: placeholders, train/test-only disjointness, user files."""
from __future__ import annotations

import random

import pytest

from uesf_sim_bridge.task.instructions import (
    PLACEHOLDERS,
    TEST_ONLY_PHRASINGS,
    TRAIN_PHRASINGS,
    InstructionFileError,
    load_phrasings,
    make_instruction,
    placeholders_of,
    render,
)

DESC = "the tall woman with a brown ponytail in a red hoodie and black jeans"


def test_every_builtin_phrasing_uses_only_known_placeholders_and_describes_the_target():
    for p in TRAIN_PHRASINGS.all + TEST_ONLY_PHRASINGS.all:
        names = {n.lower() for n in placeholders_of(p)}
        assert "description" in names and names <= set(PLACEHOLDERS), p
    for p in TRAIN_PHRASINGS.with_room + TEST_ONLY_PHRASINGS.with_room:
        assert "room" in {n.lower() for n in placeholders_of(p)}
    for p in TRAIN_PHRASINGS.without_room + TEST_ONLY_PHRASINGS.without_room:
        assert "room" not in {n.lower() for n in placeholders_of(p)}


def test_test_only_phrasings_are_disjoint_from_training():
    assert set(TRAIN_PHRASINGS.all).isdisjoint(TEST_ONLY_PHRASINGS.all)
    rng = random.Random(0)
    train_texts = {make_instruction(rng, "train", DESC, "kitchen", "woman") for _ in range(400)}
    assert train_texts <= {render(p, DESC, "kitchen", "her") for p in TRAIN_PHRASINGS.all}
    test_texts = {make_instruction(rng, "test", DESC, "kitchen", "woman") for _ in range(400)}
    unseen = test_texts - {render(p, DESC, "kitchen", "her") for p in TRAIN_PHRASINGS.all}
    assert unseen, "test split must use phrasings training never sees"
    assert len(train_texts) > 5, "synonyms must vary the wording"


def test_rendered_instruction_is_a_sentence_with_description_room_and_pronoun():
    rng = random.Random(3)
    for _ in range(50):
        text = make_instruction(rng, "test", DESC, "bedroom", "man")
        assert DESC in text.lower() and "bedroom" in text and "him" in text
        assert "{" not in text and text[0].isupper()
    no_room = make_instruction(rng, "train", DESC, None, None)
    assert "them" in no_room and "room" not in no_room.replace("bedroom", "")


def test_user_file_is_loaded_and_bad_lines_are_named(tmp_path):
    good = tmp_path / "good.txt"
    good.write_text("# my phrasings\n\nPlease find {description} in the {room} and follow {pronoun}.\n"
                    "Follow {description}.\n")
    ps = load_phrasings(good)
    assert len(ps.with_room) == 1 and len(ps.without_room) == 1
    text = make_instruction(random.Random(0), "test", DESC, "office", "woman", phrasings=ps)
    assert text.startswith("Please find the tall woman") and "office" in text

    bad = tmp_path / "bad.txt"
    bad.write_text("Find {description}.\nFind {persn} in the {room}.\n")
    with pytest.raises(InstructionFileError, match=r"bad.txt:2: unknown placeholder.*persn"):
        load_phrasings(bad)
    bad.write_text("Go to the {room} and follow {pronoun}.\n")
    with pytest.raises(InstructionFileError, match=r":1: missing placeholder \{description\}"):
        load_phrasings(bad)
    bad.write_text("Find {description in the room.\n")
    with pytest.raises(InstructionFileError, match=r":1: malformed braces"):
        load_phrasings(bad)
    bad.write_text("# only a comment\n")
    with pytest.raises(InstructionFileError, match="no phrasings"):
        load_phrasings(bad)
    with pytest.raises(InstructionFileError, match="no such"):
        load_phrasings(tmp_path / "missing.txt")


def test_bad_split_and_empty_description_are_rejected():
    with pytest.raises(ValueError, match="split"):
        make_instruction(random.Random(0), "dev", DESC, "kitchen", "man")
    with pytest.raises(ValueError, match="description"):
        render(TRAIN_PHRASINGS.all[0], "  ", "kitchen", "him")
