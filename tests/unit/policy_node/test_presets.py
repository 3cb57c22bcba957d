"""Presets: open/paper shapes on the meta device (no memory), and the local-pretrained-dir code path."""
from __future__ import annotations

import contextlib

import pytest
import torch
from transformers import DINOv3ViTConfig, DINOv3ViTModel, Qwen3Config, Qwen3ForCausalLM, SiglipConfig, SiglipModel

from uesf_policy_node.model import presets
from uesf_policy_node.model.checkpoint import load_checkpoint, save_checkpoint
from uesf_policy_node.model.modeling_seekfollow import SeekFollowVLA
from uesf_policy_node.model.tokenization import TOKENIZER_FILE, train_tiny_tokenizer

# (preset, DINOv3 width, SigLIP width, Qwen3 width)
REAL_SIZES = [("open", 384, 1152, 1024), ("paper", 1024, 1152, 2560)]


@pytest.fixture
def meta_autocast(monkeypatch):
    """DINOv3's rotary embedding opens torch.autocast(device_type=<input device>), which has no meta
    backend; on meta there is nothing to cast, so make it a no-op for these shape checks only."""
    monkeypatch.setattr(torch, "autocast", lambda *a, **k: contextlib.nullcontext())


def test_known_public_sizes():
    q = presets.QWEN3_0_6B
    assert (q["hidden_size"], q["num_hidden_layers"], q["num_attention_heads"], q["num_key_value_heads"],
            q["head_dim"], q["intermediate_size"], q["vocab_size"]) == (1024, 28, 16, 8, 128, 3072, 151936)
    q = presets.QWEN3_4B
    assert (q["hidden_size"], q["num_hidden_layers"], q["num_attention_heads"], q["num_key_value_heads"],
            q["head_dim"], q["intermediate_size"]) == (2560, 36, 32, 8, 128, 9728)
    for d, size in ((presets.DINOV3_VITS16, (384, 12, 6)), (presets.DINOV3_VITL16, (1024, 24, 16))):
        assert (d["hidden_size"], d["num_hidden_layers"], d["num_attention_heads"]) == size
        assert d["patch_size"] == 16 and d["num_register_tokens"] == 4
    s = presets.SIGLIP_SO400M_384
    assert (s["hidden_size"], s["num_hidden_layers"], s["num_attention_heads"], s["intermediate_size"],
            s["patch_size"], s["image_size"]) == (1152, 27, 16, 4304, 14, 384)


@pytest.mark.parametrize("head", ["single", "dual-pa", "dual-td"])
@pytest.mark.parametrize("preset,c_dino,c_siglip,width", REAL_SIZES)
def test_real_presets_on_meta(meta_autocast, preset, c_dino, c_siglip, width, head):
    cfg = presets.make_config(preset, head)
    with torch.device("meta"):
        model = SeekFollowVLA(cfg)
        px = torch.empty(1, 32, 3, 384, 384)
        ids = torch.zeros(1, 9, dtype=torch.long)
    assert all(p.is_meta for p in model.parameters())  # nothing allocated
    assert model.hidden_size == width == model.backbone.config.hidden_size
    assert (model.vision.dino_grid, model.vision.siglip_grid, cfg.grid_size) == (24, 27, 24)
    fine, coarse = model.encode_frames(px[0, :2], px[0, :2])
    assert fine.shape == (2, 64, c_dino + c_siglip) and coarse.shape == (2, 4, c_dino + c_siglip)
    vis = model.visual_tokens(fine[:1], coarse[:1, None].expand(1, 31, 4, -1))
    assert vis.shape == (1, 188, width) and cfg.num_visual_tokens == 188
    out = model.forward_pixels(px, px, ids)
    assert out["waypoints"].shape == (1, 10, 3) and out["e_t"].shape == (1, width)
    assert (out["alpha"] is None) == (head == "single")


def _save_tiny_pretrained(root):
    """Tiny random models in Hugging Face format, shaped like the real repos (Qwen3 as a causal LM,
    SigLIP as the full text+vision SiglipModel, DINOv3 as the bare ViT)."""
    torch.manual_seed(0)
    tok = train_tiny_tokenizer(300)
    qwen = Qwen3ForCausalLM(Qwen3Config(hidden_size=32, num_hidden_layers=1, num_attention_heads=2,
                                        num_key_value_heads=1, head_dim=16, intermediate_size=64,
                                        vocab_size=320, max_position_embeddings=256))
    siglip = SiglipModel(SiglipConfig(
        text_config=dict(hidden_size=16, num_hidden_layers=1, num_attention_heads=2, intermediate_size=32,
                         vocab_size=50),
        vision_config=dict(hidden_size=24, num_hidden_layers=1, num_attention_heads=2, intermediate_size=48,
                           patch_size=14, image_size=64)))
    dino = DINOv3ViTModel(DINOv3ViTConfig(hidden_size=16, num_hidden_layers=1, num_attention_heads=2,
                                          intermediate_size=32, patch_size=16, num_register_tokens=4,
                                          image_size=64))
    paths = {}
    for name, m in (("qwen3", qwen), ("siglip", siglip), ("dino", dino)):
        paths[name] = root / name
        m.save_pretrained(paths[name])
    tok.save(str(paths["qwen3"] / TOKENIZER_FILE))
    return paths, (qwen, siglip, dino)


def test_local_pretrained_dirs_code_path(tmp_path):
    from uesf_policy_node.model.checkpoint import build_random_model

    paths, (qwen, siglip, dino) = _save_tiny_pretrained(tmp_path / "hf")
    model, tokenizer = build_random_model("open", "dual-td", image_size=64, grid_size=4, fine_tokens=16,
                                          eos_token="[EOS]", pad_token_id=0, qwen3_path=str(paths["qwen3"]),
                                          siglip_path=str(paths["siglip"]), dino_path=str(paths["dino"]))
    cfg = model.config
    # The sizes come from the directories, not from the preset's dicts.
    assert cfg.qwen3_config["hidden_size"] == 32 and model.hidden_size == 32
    assert cfg.siglip_config["hidden_size"] == 24 and cfg.dino_config["hidden_size"] == 16
    assert model.vision.channels == 16 + 24
    # The weights are the saved ones (Qwen3's "model." prefix and SigLIP's text tower handled).
    assert torch.equal(model.backbone.embed_tokens.weight, qwen.model.embed_tokens.weight)
    assert torch.equal(model.vision.siglip.vision_model.embeddings.patch_embedding.weight,
                       siglip.vision_model.embeddings.patch_embedding.weight)
    assert torch.equal(model.vision.dino.embeddings.patch_embeddings.weight, dino.embeddings.patch_embeddings.weight)
    assert tokenizer.get_vocab_size() <= 320
    # A checkpoint of it needs none of the directories any more.
    save_checkpoint(model, tokenizer, tmp_path / "ckpt")
    for p in paths.values():
        for f in p.iterdir():
            f.unlink()
    loaded, _, lcfg = load_checkpoint(tmp_path / "ckpt")
    assert lcfg.qwen3_path is None and lcfg.qwen3_config["hidden_size"] == 32
    px = torch.randn(1, 32, 3, 64, 64)
    ids = torch.tensor([[5, 6, 7]])
    with torch.no_grad():
        a = model.forward_pixels(px, px, ids)["waypoints"]
        b = loaded.forward_pixels(px, px, ids)["waypoints"]
    assert torch.allclose(a, b, atol=1e-6)


def test_missing_local_dir_fails_without_download(tmp_path):
    cfg = presets.make_config("open", qwen3_path=str(tmp_path / "no-such-qwen"))
    with pytest.raises(FileNotFoundError, match="nothing is fetched"):
        SeekFollowVLA(cfg)


def test_unknown_preset_and_bad_overrides():
    with pytest.raises(ValueError, match="preset"):
        presets.make_config("huge")
    with pytest.raises(ValueError, match="head"):
        presets.make_config("tiny", "triple")
    with pytest.raises(ValueError, match="fine_tokens"):
        presets.make_config("tiny", fine_tokens=60)
    with pytest.raises(ValueError, match="grid"):
        presets.make_config("tiny", fine_tokens=144)
