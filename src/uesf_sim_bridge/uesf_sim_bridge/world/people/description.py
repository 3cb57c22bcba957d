"""Descriptions of people: the noun phrase an instruction names its target with.

``describe(a)`` names the salient fields (visible, and worth saying: no
'average' height, no absent accessory) unless told which; fields that cannot be
seen on this person are never named.  Skin tone is rendered but never named
(our choice: the instructions describe clothes and hair).
"""
from __future__ import annotations

from .attributes import DESCRIBABLE_FIELDS, PersonAttributes, visible_fields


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
