"""Presets: tiny (random, CPU-trainable), open (0.6B), paper (4B).

The sub-model dicts below are transformers config keyword arguments.  For open
and paper they hold the public models' key sizes, so shapes can be checked on
the meta device without any weights; real weights come only from LOCAL
directories (see `make_config(..., dino_path=..., siglip_path=..., qwen3_path=...)`).
"""
from __future__ import annotations

import copy
from typing import Any

from ..model.configuration_seekfollow import SeekFollowConfig

# ---------------------------------------------------------------------------
# Public model sizes (from their config.json files on the Hugging Face hub).
# Qwen/Qwen3-0.6B
QWEN3_0_6B: dict[str, Any] = dict(
    hidden_size=1024, num_hidden_layers=28, num_attention_heads=16, num_key_value_heads=8, head_dim=128,
    intermediate_size=3072, vocab_size=151936, max_position_embeddings=40960, rope_theta=1_000_000.0,
    rms_norm_eps=1e-6, tie_word_embeddings=True,
)
# Qwen/Qwen3-4B
QWEN3_4B: dict[str, Any] = dict(
    hidden_size=2560, num_hidden_layers=36, num_attention_heads=32, num_key_value_heads=8, head_dim=128,
    intermediate_size=9728, vocab_size=151936, max_position_embeddings=40960, rope_theta=1_000_000.0,
    rms_norm_eps=1e-6, tie_word_embeddings=True,
)
# facebook/dinov3-vits16-pretrain-lvd1689m (ViT-S/16, 4 registers, MLP ratio 4)
DINOV3_VITS16: dict[str, Any] = dict(
    hidden_size=384, num_hidden_layers=12, num_attention_heads=6, intermediate_size=1536, patch_size=16,
    num_register_tokens=4, use_gated_mlp=False, layerscale_value=1.0, image_size=384,
)
# facebook/dinov3-vitl16-pretrain-lvd1689m (ViT-L/16, 4 registers, MLP ratio 4)
DINOV3_VITL16: dict[str, Any] = dict(
    hidden_size=1024, num_hidden_layers=24, num_attention_heads=16, intermediate_size=4096, patch_size=16,
    num_register_tokens=4, use_gated_mlp=False, layerscale_value=1.0, image_size=384,
)
# google/siglip-so400m-patch14-384 (vision tower): 27 x 27 patches at 384 px
SIGLIP_SO400M_384: dict[str, Any] = dict(
    hidden_size=1152, num_hidden_layers=27, num_attention_heads=16, intermediate_size=4304, patch_size=14,
    image_size=384,
)

# ---------------------------------------------------------------------------
# tiny: the same classes, small random configs.  128 px gives DINOv3 (patch 16)
# an 8 x 8 grid = the 64 fine tokens directly; SigLIP uses patch 14 like
# so400m, giving 9 x 9 that is resampled to 8 x 8 (the same code path as
# 27 x 27 -> 24 x 24 at 384 px).  The towers are deeper than the backbone on
# purpose: at this size the per-frame vision cost is what the frame cache saves.
TINY_IMAGE_SIZE = 128
TINY_VOCAB_SIZE = 1024  # the tiny BPE tokenizer's vocabulary (tokenization.py)
TINY_DINO: dict[str, Any] = dict(
    hidden_size=160, num_hidden_layers=4, num_attention_heads=4, intermediate_size=320, patch_size=16,
    num_register_tokens=4, image_size=TINY_IMAGE_SIZE,
)
TINY_SIGLIP: dict[str, Any] = dict(
    hidden_size=160, num_hidden_layers=4, num_attention_heads=4, intermediate_size=320, patch_size=14,
    image_size=TINY_IMAGE_SIZE, vision_use_head=False,
)
TINY_QWEN3: dict[str, Any] = dict(
    hidden_size=128, num_hidden_layers=2, num_attention_heads=4, num_key_value_heads=2, head_dim=32,
    intermediate_size=256, vocab_size=TINY_VOCAB_SIZE, max_position_embeddings=512, rope_theta=10_000.0,
    rms_norm_eps=1e-6, tie_word_embeddings=False,
)

_PRESETS: dict[str, dict[str, Any]] = {
    "tiny": dict(image_size=TINY_IMAGE_SIZE, grid_size=8, dino_config=TINY_DINO, siglip_config=TINY_SIGLIP,
                 qwen3_config=TINY_QWEN3, head_hidden=256, router_hidden=128, eos_token="[EOS]",
                 pad_token_id=0),
    # Qwen3's tokenizer: <|endoftext|> (151643) pads, <|im_end|> closes the instruction.
    "open": dict(image_size=384, grid_size=24, dino_config=DINOV3_VITS16, siglip_config=SIGLIP_SO400M_384,
                 qwen3_config=QWEN3_0_6B, head_hidden=512, router_hidden=256, eos_token="<|im_end|>",
                 pad_token_id=151643),
    "paper": dict(image_size=384, grid_size=24, dino_config=DINOV3_VITL16, siglip_config=SIGLIP_SO400M_384,
                  qwen3_config=QWEN3_4B, head_hidden=1024, router_hidden=512, eos_token="<|im_end|>",
                  pad_token_id=151643),
}


def preset_names() -> tuple[str, ...]:
    return tuple(_PRESETS)


def make_config(preset: str = "tiny", head: str = "dual-td", **overrides: Any) -> SeekFollowConfig:
    """A SeekFollowConfig for a preset; keyword overrides win (e.g. qwen3_path=...)."""
    if preset not in _PRESETS:
        raise ValueError(f"preset {preset!r} unknown: use one of {preset_names()}")
    kwargs = copy.deepcopy(_PRESETS[preset])
    kwargs.update(overrides)
    return SeekFollowConfig(preset=preset, head=head, **kwargs)
