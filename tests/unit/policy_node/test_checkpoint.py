"""Checkpoint directory: round trip, every CheckpointError case, the shipped default, the tokenizer."""
from __future__ import annotations

import json
import shutil

import pytest
import torch
from safetensors.torch import load_file, save_file

from uesf_policy_node.model import checkpoint as ck
from uesf_policy_node.model.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from uesf_policy_node.model.tokenization import EOS_TOKEN, encode_instruction, load_tokenizer, train_tiny_tokenizer


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    model, tok = ck.build_random_model("tiny", "single", seed=3)
    d = save_checkpoint(model, tok, tmp_path_factory.mktemp("ckpt") / "single")
    return model, tok, d


@pytest.fixture
def copy(saved, tmp_path):
    dst = tmp_path / "c"
    shutil.copytree(saved[2], dst)
    return dst


def _one_line_error(path) -> str:
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(path)
    msg = str(info.value)
    # One short line: its length counted without the checkpoint path it names (pytest's tmp path,
    # longer under xdist), so the bound is on what the message itself says.
    assert "\n" not in msg and len(msg.replace(str(path), "")) < 280, msg
    return msg


def test_round_trip(saved):
    model, _, d = saved
    assert {p.name for p in d.iterdir()} == {"config.json", "model.safetensors", "tokenizer.json"}
    loaded, tok, cfg = load_checkpoint(d)
    assert cfg.to_dict() == model.config.to_dict()
    assert not loaded.training
    ref, got = model.state_dict(), loaded.state_dict()
    assert ref.keys() == got.keys() and all(torch.equal(ref[k], got[k]) for k in ref)
    # Non-persistent buffers (rotary frequencies, position ids, scales) are rebuilt, not loaded.
    ref_b, got_b = dict(model.named_buffers()), dict(loaded.named_buffers())
    assert ref_b.keys() == got_b.keys() and all(torch.equal(ref_b[k], got_b[k]) for k in ref_b)
    px = torch.randn(1, 32, 3, 128, 128)
    ids = torch.tensor([[5, 9, 2]])
    with torch.no_grad():
        assert torch.equal(model.forward_pixels(px, px, ids)["waypoints"],
                           loaded.forward_pixels(px, px, ids)["waypoints"])
    meta = json.loads((d / "config.json").read_text())
    for key in ("preset", "head", "image_size", "dino_mean", "siglip_std", "window", "num_waypoints", "dt",
                "waypoint_scale", "ctrl_lookahead", "max_linear", "min_linear", "max_angular", "trained",
                "qwen3_config", "dino_config", "siglip_config", "format", "format_version"):
        assert key in meta, key


def test_loading_never_unpickles(saved, monkeypatch):
    def no_pickle(*a, **k):
        raise AssertionError("torch.load called")
    monkeypatch.setattr(torch, "load", no_pickle)
    load_checkpoint(saved[2])


def test_bf16_storage_loads_as_float32(saved, tmp_path):
    model, tok, _ = saved
    d = save_checkpoint(model, tok, tmp_path / "bf16", dtype=torch.bfloat16)
    assert next(iter(load_file(str(d / "model.safetensors")).values())).dtype == torch.bfloat16
    loaded, _, _ = load_checkpoint(d)
    w = loaded.projector.net[0].weight
    assert w.dtype == torch.float32
    assert torch.allclose(w, model.projector.net[0].weight, rtol=1e-2, atol=1e-3)


def test_missing_directory(tmp_path):
    assert "make_default_checkpoint" in _one_line_error(tmp_path / "nothing")


@pytest.mark.parametrize("name", ["config.json", "model.safetensors", "tokenizer.json"])
def test_missing_file(copy, name):
    (copy / name).unlink()
    msg = _one_line_error(copy)
    assert name in msg and "missing" in msg and "make_default_checkpoint" in msg


def test_bad_json(copy):
    (copy / "config.json").write_text("{ not json")
    assert "not valid JSON" in _one_line_error(copy)


@pytest.mark.parametrize("key,value", [("format", "lerobot"), ("format_version", 99)])
def test_wrong_format_or_version(copy, key, value):
    d = json.loads((copy / "config.json").read_text())
    d[key] = value
    (copy / "config.json").write_text(json.dumps(d))
    assert "format" in _one_line_error(copy)


@pytest.mark.parametrize("key,value,words", [("head", "triple", "head"), ("window", 0, "window"),
                                             ("unknown_key", 1, "unknown")])
def test_invalid_config_value(copy, key, value, words):
    d = json.loads((copy / "config.json").read_text())
    d[key] = value
    (copy / "config.json").write_text(json.dumps(d))
    assert words in _one_line_error(copy)


def test_shape_mismatch(copy):
    d = json.loads((copy / "config.json").read_text())
    d["head_hidden"] = 64  # the file holds 256-wide heads
    (copy / "config.json").write_text(json.dumps(d))
    msg = _one_line_error(copy)
    assert "shape" in msg and "head" in msg


def test_head_variant_mismatch(copy):
    d = json.loads((copy / "config.json").read_text())
    d["head"] = "dual-td"  # the file holds a single head
    (copy / "config.json").write_text(json.dumps(d))
    assert "missing tensors" in _one_line_error(copy)


def test_convert_head_keeps_the_trunk_and_carries_the_action_heads():
    """Three heads from one starting point: every tower, projector and backbone tensor is kept;
    dual-td <-> dual-pa keep the heads and router; to single the follow head is carried; from
    single both heads copy it and the router is new."""
    model, _ = ck.build_random_model("tiny", "dual-td", seed=5)
    trunk = {k: v for k, v in model.state_dict().items()
             if not k.startswith(("seek_head.", "follow_head.", "router.", "head."))}
    e = torch.randn(4, model.hidden_size)
    pa = ck.convert_head(model, "dual-pa")
    assert pa.config.head == "dual-pa" and model.config.head == "dual-td"      # the source is untouched
    for k, v in model.state_dict().items():
        assert torch.equal(pa.state_dict()[k], v), k
    single = ck.convert_head(model, "single").eval()
    assert set(single.state_dict()) == set(trunk) | {k for k in single.state_dict() if k.startswith("head.")}
    for k, v in trunk.items():
        assert torch.equal(single.state_dict()[k], v), k
    with torch.no_grad():
        assert torch.equal(single.heads(e)["waypoints"], model.eval().follow_head(e))
        back = ck.convert_head(single, "dual-td").eval()
        assert torch.equal(back.seek_head(e), back.follow_head(e))
        assert torch.equal(back.follow_head(e), single.head(e))
    assert ck.convert_head(model, "dual-td") is model
    with pytest.raises(ValueError, match="unknown head"):
        ck.convert_head(model, "triple")


@pytest.mark.parametrize("name,damage", [
    ("model.safetensors", lambda b: b"\x00garbage" * 10),
    ("model.safetensors", lambda b: b[: len(b) // 2]),                  # truncated
    ("tokenizer.json", lambda b: b[: len(b) // 2]),                     # truncated JSON
    ("tokenizer.json", lambda b: b.replace(b'"model"', b'"m0del"', 1)),  # wrong structure
])
def test_corrupt_weights_or_tokenizer(copy, name, damage):
    f = copy / name
    f.write_bytes(damage(f.read_bytes()))
    assert name in _one_line_error(copy)


@pytest.mark.parametrize("key,value,field", [
    ("dino_path", "/nonexistent/dinov3", "dino_path"),                 # names a pretrained dir
    ("qwen3_config", {"hidden_size": "wide"}, "qwen3_config"),         # bad value inside
    ("qwen3_config", {"intermediate_size": -5}, "qwen3_config"),       # negative size
    ("qwen3_config", {"rope_scaling": {"rope_type": "bogus"}}, "qwen3_config"),
    ("siglip_config", {"patch_size": 0}, "siglip_config"),
    ("image_size", 128.5, "image_size"),                               # non-integer
    ("image_size", "128", "image_size"),
    ("dt", float("nan"), "dt"),                                        # non-finite (json NaN)
    ("trained", "yes", "trained"),
    ("dino_mean", [0.4, "x", 0.4], "dino_mean"),
])
def test_config_that_cannot_build_a_model_is_one_line_naming_the_field(copy, key, value, field):
    d = json.loads((copy / "config.json").read_text())
    d[key] = {**d[key], **value} if isinstance(value, dict) else value
    (copy / "config.json").write_text(json.dumps(d))
    msg = _one_line_error(copy)
    assert "config.json" in msg and repr(field) in msg, msg


def test_corrupt_tokenizer(copy):
    (copy / "tokenizer.json").write_text("{}")
    assert "tokenizer.json" in _one_line_error(copy)


def test_missing_tensor(copy):
    state = load_file(str(copy / "model.safetensors"))
    state.pop("projector.net.0.weight")
    save_file(state, str(copy / "model.safetensors"))
    assert "missing" in _one_line_error(copy)


# ----------------------------------------------------------------------- default
def test_make_default_is_deterministic_small_and_untrained(tmp_path):
    a = tmp_path / "a"
    assert ck.make_default_main(["--out", str(a), "--seed", "0"]) == 0
    b = ck.make_default_checkpoint(tmp_path / "b", seed=0)
    for name in ("model.safetensors", "tokenizer.json", "config.json"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    assert sum(p.stat().st_size for p in a.iterdir()) < 25 * 1024 * 1024
    cfg = json.loads((a / "config.json").read_text())
    assert cfg["trained"] is False and cfg["head"] == "dual-td" and cfg["preset"] == "tiny"
    other = ck.make_default_checkpoint(tmp_path / "c", seed=1)
    assert (other / "model.safetensors").read_bytes() != (a / "model.safetensors").read_bytes()


def test_shipped_default_saves_back_to_the_same_bytes(tmp_path):
    """Load + save of the shipped default (trained or not) reproduces its files: the format
    is stable and the committed files are what save_checkpoint writes."""
    shipped = ck.default_checkpoint_dir()
    stored = json.loads((shipped / "config.json").read_text())
    model, tok, _ = load_checkpoint(None)
    again = save_checkpoint(model, tok, tmp_path / "again",
                            dtype=getattr(torch, stored.get("weights_dtype", "float32")))
    for name in ("model.safetensors", "tokenizer.json"):
        assert (again / name).read_bytes() == (shipped / name).read_bytes(), name
    resaved = json.loads((again / "config.json").read_text())
    # Fields added to the config since the default was written appear with their defaults.
    assert {k: resaved[k] for k in stored} == stored


def test_shipped_default_loads():
    model, tok, cfg = load_checkpoint(None)
    assert cfg.preset == "tiny" and cfg.head == "dual-td"
    assert tok.get_vocab_size() <= cfg.qwen3_config["vocab_size"]


def test_shipped_default_has_a_model_card_for_these_weights():
    """A trained default ships with MODEL_CARD.md naming the sha256 of the very weights."""
    import hashlib
    shipped = ck.default_checkpoint_dir()
    cfg = json.loads((shipped / "config.json").read_text())
    assert sum(p.stat().st_size for p in shipped.iterdir()) < 25 * 1024 * 1024
    if not cfg["trained"]:
        pytest.skip("the shipped default is the untrained placeholder")
    card = (shipped / "MODEL_CARD.md").read_text(encoding="utf-8")
    sha = hashlib.sha256((shipped / "model.safetensors").read_bytes()).hexdigest()
    assert sha in card, "MODEL_CARD.md does not name the sha256 of the shipped model.safetensors"
    for needed in ("ros2 run uesf_policy_node train", "gen_data", "TSR"):
        assert needed in card, f"MODEL_CARD.md lacks {needed!r}"


# --------------------------------------------------------------------- tokenizer
def test_tokenizer_round_trip(saved):
    tok = load_tokenizer(saved[2])
    for text in ("Find the blond-haired man wearing a black leather jacket in the bedroom and follow him.",
                 "Locate the woman in the teal poncho near the conservatory; follow her!",  # unseen words
                 "Folge der Frau mit dem roten Hut – bitte 3,5 m Abstand."):  # non-ASCII
        ids = tok.encode(text, add_special_tokens=False).ids
        assert tok.decode(ids) == text
    known = tok.encode("find the man in the kitchen", add_special_tokens=False).ids
    unseen = tok.encode("qzx vwk jjq", add_special_tokens=False).ids
    assert len(known) < len(unseen)  # merges learnt from the instruction corpus


def test_encode_instruction_eos_truncation_and_empty(saved):
    tok = load_tokenizer(saved[2])
    ids = encode_instruction(tok, "  find her  ", 64, EOS_TOKEN)
    assert ids.shape[0] == 1 and ids[0, -1].item() == tok.token_to_id(EOS_TOKEN)
    assert tok.decode(ids[0, :-1].tolist()) == "find her"
    long = encode_instruction(tok, "find the man " * 50, 16, EOS_TOKEN)
    assert long.shape == (1, 16) and long[0, -1].item() == tok.token_to_id(EOS_TOKEN)
    for bad in ("", "   \n"):
        with pytest.raises(ValueError, match="empty instruction"):
            encode_instruction(tok, bad, 64, EOS_TOKEN)


def test_tokenizer_training_is_deterministic():
    assert train_tiny_tokenizer(400).to_str() == train_tiny_tokenizer(400).to_str()
