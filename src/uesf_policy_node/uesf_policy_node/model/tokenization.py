"""Instruction tokenizer: tokenizers' tokenizer.json, trained on template text for the tiny preset.

open/paper checkpoints carry Qwen3's own tokenizer.json (copied from the local
model directory); both load with `tokenizers.Tokenizer.from_file`, so loading
runs no code.
"""
from __future__ import annotations

import itertools
import random
from pathlib import Path

import torch
from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers

TOKENIZER_FILE = "tokenizer.json"
# Special tokens of the tiny tokenizer; ids 0, 1, 2 in this order.
PAD_TOKEN, UNK_TOKEN, EOS_TOKEN = "[PAD]", "[UNK]", "[EOS]"

# Small local template list for the tiny tokenizer's training corpus.  It only
# shapes the BPE merges: ByteLevel BPE encodes ANY text, seen or not.
_COLOURS = ("black", "white", "red", "blue", "green", "yellow", "orange", "purple", "pink", "brown", "grey",
            "gray", "beige", "navy", "dark", "light", "blond", "blonde", "auburn", "silver")
_CLOTHES = ("t-shirt", "shirt", "hoodie", "sweater", "jacket", "leather jacket", "coat", "dress", "tank top",
            "blouse", "jeans", "trousers", "pants", "shorts", "skirt", "leggings", "suit", "vest")
_HAIR = ("short hair", "long hair", "a ponytail", "curly hair", "a bun", "braids", "a buzz cut", "bald head",
         "wavy hair", "straight hair")
_PEOPLE = ("man", "woman", "person", "tall man", "short woman", "tall woman", "short man", "guy", "lady")
_EXTRAS = ("a hat", "a cap", "glasses", "sunglasses", "a backpack", "a beanie")
_ROOMS = ("living room", "kitchen", "bedroom", "bathroom", "office", "dining room", "hallway", "study",
          "lounge", "corridor")
_TEMPLATES = (
    "Find the {p} with {h} wearing a {c1} {cl1} and {c2} {cl2} in the {r} and follow {o}.",
    "Go to the {r}, look for the {p} in a {c1} {cl1}, then follow {o}.",
    "Search the {r} for the {p} with {h} and {x}, and keep following {o}.",
    "Locate the {c1}-haired {p} wearing {c2} {cl2} in the {r}; follow {o} closely.",
    "Seek out the {p} in the {c1} {cl1} near the {r} and stay behind {o}.",
    "Track down the {p} with {x} in the {r} and walk after {o}.",
    "find the {p} wearing a {c1} {cl1} and follow {o}",
    "Please find the {p} who has {h} and follow {o} around the apartment.",
)


def instruction_corpus(n: int = 4000, seed: int = 0) -> list[str]:
    """A deterministic list of seek-and-follow instructions built from the templates above."""
    rng = random.Random(seed)
    out = []
    for _ in range(n):
        out.append(rng.choice(_TEMPLATES).format(
            p=rng.choice(_PEOPLE), h=rng.choice(_HAIR), c1=rng.choice(_COLOURS), c2=rng.choice(_COLOURS),
            cl1=rng.choice(_CLOTHES), cl2=rng.choice(_CLOTHES), r=rng.choice(_ROOMS), x=rng.choice(_EXTRAS),
            o=rng.choice(("him", "her", "them"))))
    # Every vocabulary word at least once, so each gets its merges.
    out.extend(" ".join(words) for words in itertools.zip_longest(
        _COLOURS, _CLOTHES, _HAIR, _PEOPLE, _EXTRAS, _ROOMS, fillvalue=""))
    return out


def train_tiny_tokenizer(vocab_size: int, seed: int = 0) -> Tokenizer:
    """Byte-level BPE (exact round trip for any text) trained on `instruction_corpus`."""
    tok = Tokenizer(models.BPE(unk_token=UNK_TOKEN))
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(vocab_size=vocab_size, special_tokens=[PAD_TOKEN, UNK_TOKEN, EOS_TOKEN],
                                  initial_alphabet=pre_tokenizers.ByteLevel.alphabet(), show_progress=False)
    tok.train_from_iterator(instruction_corpus(seed=seed), trainer=trainer)
    return tok


def load_tokenizer(directory: str | Path) -> Tokenizer:
    return Tokenizer.from_file(str(Path(directory) / TOKENIZER_FILE))


def encode_instruction(tok: Tokenizer, text: str, max_tokens: int, eos_token: str | None) -> torch.Tensor:
    """Instruction -> (1, L) long ids (no special tokens added by the tokenizer; our EOS appended).

    E_T is read at the last position, i.e. at the EOS token when there is one.
    Raises ValueError on an empty / whitespace instruction.
    """
    if not isinstance(text, str) or not text.strip():
        raise ValueError("empty instruction: give a sentence such as 'Find the man in the red jacket in the "
                         "kitchen and follow him.'")
    ids = tok.encode(text.strip(), add_special_tokens=False).ids
    eos = tok.token_to_id(eos_token) if eos_token else None
    budget = max_tokens - (1 if eos is not None else 0)
    ids = ids[:budget] + ([eos] if eos is not None else [])
    return torch.tensor([ids], dtype=torch.long)
