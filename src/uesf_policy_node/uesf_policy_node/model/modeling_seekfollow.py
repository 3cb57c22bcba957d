"""SeekFollow-VLA in plain torch + transformers (model.md; paper Sec. 4.3-4.5).

Frame -> DINOv3 + SigLIP patch grids, aligned to one H_p x W_p grid, channels
concatenated (C = C_dino + C_siglip) -> GridPool to 64 (current frame) or 4
(history frame) tokens -> Projector (C -> D) -> Qwen3 with
inputs_embeds = [visual tokens (188); instruction embeddings] -> E_T = final
hidden state at the last valid position -> action head(s) (+ router) ->
M x 3 waypoints in tanh units (multiply by `waypoint_scale` for metres/radians).

Shapes: B batch, N frames, T window (32), K history (31), M waypoints (10),
C vision channels, D backbone width, L instruction tokens.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn
from transformers import DINOv3ViTConfig, DINOv3ViTModel, Qwen3Config, Qwen3Model, SiglipVisionConfig, SiglipVisionModel

from ..model.configuration_seekfollow import SeekFollowConfig

# Keys of a transformers config dict that describe the file, not the model.
_CONFIG_META_KEYS = ("transformers_version", "architectures", "_name_or_path", "torch_dtype", "dtype",
                     "_attn_implementation_autoset", "model_type")
# Attention kernel for every sub-model: PyTorch SDPA (exact; fast on CPU and GPU).
ATTN_IMPLEMENTATION = "sdpa"
# Router output order: index 0 = seek head, 1 = follow head (matches z: 0 seek, 1 follow).
SEEK, FOLLOW = 0, 1


def _clean_config_dict(d: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in d.items() if k not in _CONFIG_META_KEYS and not k.startswith("_")}


def check_pretrained_dir(path: str) -> None:
    """FileNotFoundError unless `path` is a local Hugging Face model directory."""
    if not (Path(path) / "config.json").is_file():
        raise FileNotFoundError(f"{path} is not a local pretrained model directory (no config.json): download "
                                f"the weights yourself (e.g. `hf download <repo> --local-dir {path}`) and pass "
                                "that directory; nothing is fetched at run time")


def _build_submodel(model_cls, config_cls, config_dict: dict[str, Any], path: str | None):
    """Build one transformers sub-model: from a LOCAL pretrained dir if `path`, else from the dict.

    Returns (model, config dict actually used), so a checkpoint records the real sizes.
    """
    if path:
        check_pretrained_dir(path)
        # local_files_only: never fetch anything at run time (model.md, Presets).
        model = model_cls.from_pretrained(path, local_files_only=True, attn_implementation=ATTN_IMPLEMENTATION,
                                          torch_dtype=torch.float32)
        return model, _clean_config_dict(model.config.to_diff_dict())
    cfg = config_cls(**_clean_config_dict(config_dict), attn_implementation=ATTN_IMPLEMENTATION)
    return model_cls(cfg), dict(config_dict)


# ---------------------------------------------------------------------------
# Patch grids
def tokens_to_grid(tokens: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """(N, h*w, C) patch tokens in row-major order -> (N, C, h, w)."""
    n, hw, c = tokens.shape
    if hw != h * w:
        raise ValueError(f"{hw} patch tokens do not form a {h}x{w} grid")
    return tokens.transpose(1, 2).reshape(n, c, h, w)


def align_grid(grid: torch.Tensor, size: int) -> torch.Tensor:
    """Resample a (N, C, h, w) patch grid to (N, C, size, size).

    Coarser grids are upsampled bilinearly; finer ones are area-averaged
    (adaptive average pooling), e.g. SigLIP's 27 x 27 -> 24 x 24 at 384 px.
    """
    h, w = grid.shape[-2:]
    if (h, w) == (size, size):
        return grid
    if h >= size and w >= size:
        return F.adaptive_avg_pool2d(grid, (size, size))
    return F.interpolate(grid, size=(size, size), mode="bilinear", align_corners=False)


def grid_pool(grid: torch.Tensor, n: int) -> torch.Tensor:
    """GridPool(V, n): adaptive average pool of (N, C, H, W) to sqrt(n) x sqrt(n) -> (N, n, C), row-major."""
    side = math.isqrt(n)
    if side * side != n:
        raise ValueError(f"GridPool needs a square token count, got {n}")
    pooled = F.adaptive_avg_pool2d(grid, (side, side))  # (N, C, s, s)
    return pooled.flatten(2).transpose(1, 2)  # (N, s*s, C)


class VisionTowers(nn.Module):
    """DINOv3 + SigLIP at the same input size -> one aligned (N, C_dino + C_siglip, H_p, W_p) grid."""

    def __init__(self, config: SeekFollowConfig):
        super().__init__()
        self.dino, config.dino_config = _build_submodel(DINOv3ViTModel, DINOv3ViTConfig, config.dino_config,
                                                        config.dino_path)
        self.siglip, config.siglip_config = _build_submodel(SiglipVisionModel, SiglipVisionConfig,
                                                            config.siglip_config, config.siglip_path)
        self.grid_size = config.grid_size
        dcfg, scfg = self.dino.config, self.siglip.config
        # CLS + register tokens come first in DINOv3's sequence; we drop them.
        self.dino_prefix = 1 + int(getattr(dcfg, "num_register_tokens", 0))
        self.dino_grid = config.image_size // dcfg.patch_size
        self.siglip_grid = config.image_size // scfg.patch_size
        if scfg.image_size != config.image_size:
            raise ValueError(f"SigLIP was built for {scfg.image_size} px but image_size is {config.image_size}: "
                             "use the same input size for both towers")
        self.channels = dcfg.hidden_size + scfg.hidden_size  # C

    def forward(self, dino_pixels: torch.Tensor, siglip_pixels: torch.Tensor) -> torch.Tensor:
        # dino_pixels, siglip_pixels: (N, 3, S, S), each normalised with its tower's statistics
        d = self.dino(pixel_values=dino_pixels).last_hidden_state[:, self.dino_prefix:]  # (N, gd*gd, Cd)
        s = self.siglip(pixel_values=siglip_pixels).last_hidden_state  # (N, gs*gs, Cs); no CLS in SigLIP
        d = align_grid(tokens_to_grid(d, self.dino_grid, self.dino_grid), self.grid_size)
        s = align_grid(tokens_to_grid(s, self.siglip_grid, self.siglip_grid), self.grid_size)
        return torch.cat([d, s], dim=1)  # (N, C, H_p, W_p)


class Projector(nn.Module):
    """Two-layer MLP C -> D (Linear, GELU, Linear)."""

    def __init__(self, c_in: int, d: int):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(c_in, d), nn.GELU(), nn.Linear(d, d))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class ActionHead(nn.Module):
    """LayerNorm, Linear, GELU, Linear, GELU, Linear -> M*3, tanh, reshape (M, 3)."""

    def __init__(self, d: int, hidden: int, num_waypoints: int, action_dim: int = 3):
        super().__init__()
        self.m, self.a = num_waypoints, action_dim
        self.net = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, hidden), nn.GELU(), nn.Linear(hidden, hidden),
                                 nn.GELU(), nn.Linear(hidden, num_waypoints * action_dim))

    def forward(self, e: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(e)).view(e.shape[0], self.m, self.a)  # (B, M, 3)


class Router(nn.Module):
    """Phase-aware / task-driven router: 3-layer MLP -> 2 logits (seek, follow)."""

    def __init__(self, d: int, hidden: int):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(d, hidden), nn.GELU(), nn.Linear(hidden, hidden), nn.GELU(),
                                 nn.Linear(hidden, 2))

    def forward(self, e: torch.Tensor) -> torch.Tensor:
        return self.net(e)  # (B, 2)


def _grouped_ce(logits: torch.Tensor, sizes, labels, names) -> tuple[torch.Tensor, dict[str, float]]:
    """One linear head's logits split into groups of ``sizes``: the mean cross-entropy of the groups
    against ``labels`` (each (B,)) and each group's accuracy, as "aux_<name>_acc"."""
    parts = logits.split(list(sizes), dim=-1)
    labels = [y.long() for y in labels]
    accs = {f"aux_{n}_acc": float((p.argmax(-1) == y).float().mean()) for n, p, y in zip(names, parts, labels)}
    return sum(F.cross_entropy(p, y) for p, y in zip(parts, labels)) / len(parts), accs


def masked_waypoint_mse(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean squared error over the valid entries; exactly 0 (not NaN) when none is valid.

    pred, target: (B, M, 3); mask: (B, M) or (B, M, 3) bool/0-1.  Invalid targets may hold NaN.
    """
    if mask.dim() == pred.dim() - 1:
        mask = mask.unsqueeze(-1)
    mask = mask.to(torch.bool).expand_as(pred)
    diff = torch.where(mask, pred - torch.nan_to_num(target), torch.zeros_like(pred))
    count = mask.sum()
    return (diff * diff).sum() / count.clamp(min=1).to(pred.dtype)


class SeekFollowVLA(nn.Module):
    """The full policy.  `config` is updated in place with the sub-model sizes actually built."""

    def __init__(self, config: SeekFollowConfig):
        super().__init__()
        for path in (config.dino_path, config.siglip_path, config.qwen3_path):
            if path:
                check_pretrained_dir(path)  # fail before building anything large
        self.config = config
        self.vision = VisionTowers(config)
        self.backbone, config.qwen3_config = _build_submodel(Qwen3Model, Qwen3Config, config.qwen3_config,
                                                             config.qwen3_path)
        d = self.backbone.config.hidden_size  # backbone width D
        self.hidden_size = d
        self.projector = Projector(self.vision.channels, d)
        m = config.num_waypoints
        if config.is_dual:
            self.seek_head = ActionHead(d, config.head_hidden, m)
            self.follow_head = ActionHead(d, config.head_hidden, m)
            self.router = Router(d, config.router_hidden)
        else:
            self.head = ActionHead(d, config.head_hidden, m)
        self.register_buffer("waypoint_scale", torch.tensor(config.waypoint_scale, dtype=torch.float32),
                             persistent=False)
        if config.aux_heads:
            self.enable_aux_heads()
        if config.memory_bins:
            self.enable_memory_head(config.memory_bins)
        if config.grid_pos_embed:
            self.enable_grid_pos_embed()
        if config.target_patch_weight > 0:
            self.enable_target_patch_head()

    def enable_grid_pos_embed(self) -> None:
        """Add the learnt 2-D position embedding of the visual tokens if the model has none yet:
        fine_pos (fine_tokens, D) for the current frame's grid, coarse_pos (coarse_tokens, D) for every
        history frame's, row-major like the tokens; N(0, 0.02) like the backbone's embeddings."""
        self.config.grid_pos_embed = True
        if not hasattr(self, "fine_pos"):
            d = self.hidden_size
            self.fine_pos = nn.Parameter(torch.randn(self.config.fine_tokens, d) * 0.02)
            self.coarse_pos = nn.Parameter(torch.randn(self.config.coarse_tokens, d) * 0.02)

    def aux_sizes(self) -> list[int]:
        """Logit counts of the auxiliary heads: visible (2), bearing (bins + invalid), distance (bins + invalid)."""
        c = self.config
        return [2, c.aux_bearing_bins + 1, len(c.aux_distance_edges) + 2]

    def enable_aux_heads(self) -> None:
        """Add the auxiliary target heads (a linear map from E_T) if the model has none yet."""
        self.config.aux_heads = True
        if not hasattr(self, "aux_head"):
            self.aux_head = nn.Linear(self.hidden_size, sum(self.aux_sizes()))

    def memory_sizes(self) -> list[int]:
        """Logit counts of the memory head: last-seen sector (memory_bins + invalid), distance (bins + invalid)."""
        c = self.config
        return [c.memory_bins + 1, len(c.aux_distance_edges) + 2]

    def enable_memory_head(self, bins: int) -> None:
        """Add the memory head (a linear map from E_T to the target's last-seen sector and distance)."""
        if hasattr(self, "memory_head") and bins != self.config.memory_bins:
            raise ValueError(f"the model has a memory head of {self.config.memory_bins} sectors, not {bins}")
        self.config.memory_bins = int(bins)
        if not hasattr(self, "memory_head"):
            self.memory_head = nn.Linear(self.hidden_size, sum(self.memory_sizes()))

    def enable_target_patch_head(self) -> None:
        """Add the target-patch head (a linear map from each current-frame fine token's final hidden
        state to one logit: the patch shows the target) if the model has none yet."""
        if self.config.token_order != "text_then_visual":
            raise ValueError("the target-patch head needs token_order 'text_then_visual' (the patches must "
                             f"have seen the instruction), the model has {self.config.token_order!r}")
        if not hasattr(self, "target_patch_head"):
            self.target_patch_head = nn.Linear(self.hidden_size, 1)

    # ------------------------------------------------------------------ vision
    def encode_frames(self, dino_pixels: torch.Tensor,
                      siglip_pixels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Encode N frames once: -> fine (N, fine_tokens, C), coarse (N, coarse_tokens, C).

        A trainer encodes every frame of an episode once and gathers windows with
        `window_tokens`; the runtime caches these per frame.
        """
        grid = self.vision(dino_pixels, siglip_pixels)  # (N, C, H_p, W_p)
        return grid_pool(grid, self.config.fine_tokens), grid_pool(grid, self.config.coarse_tokens)

    @staticmethod
    def window_tokens(fine: torch.Tensor, coarse: torch.Tensor,
                      frame_index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Gather windows from per-frame tokens: frame_index (B, T) long, oldest first, last = current.

        fine (N, n_f, C), coarse (N, n_c, C) -> current fine (B, n_f, C), history coarse (B, T-1, n_c, C).
        """
        return fine[frame_index[:, -1]], coarse[frame_index[:, :-1]]

    def visual_tokens(self, fine: torch.Tensor, coarse_history: torch.Tensor) -> torch.Tensor:
        """Token order: history coarse tokens oldest first, then the current frame's fine tokens.

        fine (B, 64, C), coarse_history (B, 31, 4, C) -> projected (B, 31*4 + 64 = 188, D).
        """
        b, t = fine.shape[0], coarse_history.shape[1]
        seq = torch.cat([coarse_history.reshape(b, -1, coarse_history.shape[-1]), fine], dim=1)  # (B, 188, C)
        vis = self.projector(seq)
        if self.config.grid_pos_embed:
            pos = torch.cat([self.coarse_pos.repeat(t, 1), self.fine_pos], dim=0)  # (188, D)
            vis = vis + pos.to(vis.dtype)
        return vis

    # ---------------------------------------------------------------- backbone
    def sequence(self, vis: torch.Tensor, input_ids: torch.Tensor, attention_mask: torch.Tensor | None,
                 vis_mask: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor | None, int]:
        """The backbone's input in the config's token order (docs/model.md):
        -> embeds (B, S, D), mask (B, S) long (None when every position is real), index of the first
        fine token.  vis (B, V, D) projected visual tokens; input_ids (B, L) right-padded, the EOS the
        last real token of each row; attention_mask (B, L); vis_mask (B, V).

        visual_then_text: [vis][instruction ... EOS][pads].  text_then_visual: [pads][instruction
        without its EOS][vis][EOS], the instruction right-aligned so that its padding comes first and
        E_T is always the last position; RoPE is relative, so the real tokens see each other as in an
        unpadded sequence (the runtime's)."""
        txt = self.backbone.embed_tokens(input_ids).to(vis.dtype)  # (B, L, D)
        b, n_vis = vis.shape[0], vis.shape[1]
        first_fine = n_vis - self.config.fine_tokens
        if self.config.token_order == "visual_then_text":
            embeds = torch.cat([vis, txt], dim=1)
            if attention_mask is None and vis_mask is None:
                return embeds, None, first_fine
            vm = torch.ones(b, n_vis, dtype=torch.long, device=vis.device) if vis_mask is None else vis_mask
            am = torch.ones_like(input_ids) if attention_mask is None else attention_mask
            return embeds, torch.cat([vm.long(), am.long()], dim=1), first_fine
        width = txt.shape[1] - 1
        if attention_mask is None:
            instr, eos, instr_mask = txt[:, :-1], txt[:, -1:], None
        else:
            lengths = attention_mask.long().sum(dim=1)                                    # (B,) with EOS
            src = torch.arange(width, device=txt.device)[None, :] - (width + 1 - lengths)[:, None]  # (B, W)
            real = src >= 0
            instr = torch.gather(txt, 1, src.clamp(min=0)[..., None].expand(-1, -1, txt.shape[-1]))
            instr = instr * real[..., None].to(instr.dtype)
            eos = txt[torch.arange(b, device=txt.device), lengths - 1][:, None]         # (B, 1, D)
            instr_mask = real.long()
        embeds = torch.cat([instr, vis, eos], dim=1)
        if instr_mask is None and vis_mask is None:
            return embeds, None, width + first_fine
        ones = torch.ones(b, 1, dtype=torch.long, device=vis.device)
        parts = [instr_mask if instr_mask is not None else ones.expand(b, width),
                 vis_mask.long() if vis_mask is not None else ones.expand(b, n_vis), ones]
        return embeds, torch.cat(parts, dim=1), width + first_fine

    def forward_tokens(self, fine: torch.Tensor, coarse_history: torch.Tensor, input_ids: torch.Tensor,
                       attention_mask: torch.Tensor | None = None,
                       history_mask: torch.Tensor | None = None,
                       last_only: bool = False, patch_hidden: bool = False) -> dict[str, torch.Tensor | None]:
        """Run backbone and heads from cached vision tokens.

        fine (B, 64, C); coarse_history (B, 31, 4, C); input_ids (B, L) right-padded;
        attention_mask (B, L) 1 = real token; history_mask (B, 31) 1 = real history frame
        (the runtime repeats the first frame instead and passes None).
        last_only (only without masks): the last decoder layer runs its query, output
        projection and MLP at the last position only, the one E_T reads (see
        `_last_position_hidden`); equal to the full pass within float32 rounding.
        patch_hidden: also return "patch_hidden" (B, 64, D), the final hidden states of the current
        frame's fine tokens (the target-patch head's input).
        Returns waypoints (B, M, 3) in tanh units, alpha (B, 2) | None, logits (B, 2) | None, e_t (B, D).
        """
        b = fine.shape[0]
        vis = self.visual_tokens(fine, coarse_history)  # (B, V, D)
        vis_mask = None
        if history_mask is not None:
            n_coarse = coarse_history.shape[1] * coarse_history.shape[2]
            vis_mask = torch.ones(b, vis.shape[1], dtype=torch.long, device=vis.device)
            vis_mask[:, :n_coarse] = history_mask.to(torch.long).repeat_interleave(coarse_history.shape[2], dim=1)
        embeds, mask, first_fine = self.sequence(vis, input_ids, attention_mask, vis_mask)
        if mask is None:
            # Every position is real (the runtime's case): plain causal attention, E_T = last position.
            # (No data-dependent mask checks either, so this path also runs on the meta device.)
            if last_only and not patch_hidden and self._last_only_supported():
                return self.heads(self._last_position_hidden(embeds))
            hidden = self.backbone(inputs_embeds=embeds).last_hidden_state  # (B, S, D)
            out = self.heads(hidden[:, -1])
        else:
            hidden = self.backbone(inputs_embeds=embeds, attention_mask=mask).last_hidden_state  # (B, S, D)
            # E_T: the last VALID position (right padding of visual_then_text; always the last one
            # in text_then_visual).
            pos = torch.arange(mask.shape[1], device=mask.device)
            last = (mask * pos).argmax(dim=1)  # (B,)
            out = self.heads(hidden[torch.arange(b, device=hidden.device), last])
        if patch_hidden:
            out["patch_hidden"] = hidden[:, first_fine:first_fine + self.config.fine_tokens]
        return out

    def _last_only_supported(self) -> bool:
        bb = self.backbone
        cfg = bb.config
        return (not getattr(bb, "has_sliding_layers", True)
                and cfg._attn_implementation in ("sdpa", "eager") and len(bb.layers) >= 1)

    def _last_position_hidden(self, embeds: torch.Tensor) -> torch.Tensor:
        """Qwen3Model(inputs_embeds=embeds).last_hidden_state[:, -1], computing less.

        embeds (B, S, D), every position real, causal.  Layers 1..n-1 run as in
        Qwen3Model.forward (the same modules, rotary embedding and causal mask).  Only the
        last position of the last layer is read, and in a causal decoder it needs that
        layer's keys and values at every position but its query, attention output,
        output projection and MLP at the last position only: the rest of the last
        layer (about 90% of its multiply-adds) is skipped.  The same float32 operations on the
        rows that are kept, so it equals the full pass up to kernel summation order.
        Returns (B, D).
        """
        from transformers.masking_utils import create_causal_mask
        from transformers.modeling_utils import ALL_ATTENTION_FUNCTIONS
        from transformers.models.qwen3.modeling_qwen3 import apply_rotary_pos_emb, eager_attention_forward

        bb = self.backbone
        b, seq, _ = embeds.shape
        cache_position = torch.arange(seq, device=embeds.device)
        position_ids = cache_position.unsqueeze(0)
        # No position_ids here: with them and no cache, transformers looks for packed sequences
        # and builds an explicit (S, S) mask; without, SDPA gets None and runs is_causal, as
        # in Qwen3Model.forward (which passes its cache).
        mask = create_causal_mask(config=bb.config, input_embeds=embeds, attention_mask=None,
                                  cache_position=cache_position, past_key_values=None)
        cos, sin = bb.rotary_emb(embeds, position_ids)  # (1, S, head_dim) each
        hidden = embeds
        for layer in bb.layers[:-1]:
            hidden = layer(hidden, attention_mask=mask, position_ids=position_ids,
                           position_embeddings=(cos, sin))
        layer = bb.layers[-1]
        attn = layer.self_attn
        x = layer.input_layernorm(hidden)  # (B, S, D)
        k = attn.k_norm(attn.k_proj(x).view(b, seq, -1, attn.head_dim)).transpose(1, 2)  # (B, Hkv, S, hd)
        v = attn.v_proj(x).view(b, seq, -1, attn.head_dim).transpose(1, 2)
        q = attn.q_norm(attn.q_proj(x[:, -1:]).view(b, 1, -1, attn.head_dim)).transpose(1, 2)  # (B, H, 1, hd)
        q, _ = apply_rotary_pos_emb(q, q, cos[:, -1:], sin[:, -1:])
        _, k = apply_rotary_pos_emb(k, k, cos, sin)
        attention = (eager_attention_forward if bb.config._attn_implementation == "eager"
                     else ALL_ATTENTION_FUNCTIONS[bb.config._attn_implementation])
        # The last query sees every key: no mask (SDPA then runs non-causal for a 1-long query).
        out, _ = attention(attn, q, k, v, None, dropout=0.0, scaling=attn.scaling,
                           sliding_window=attn.sliding_window)  # (B, 1, H, hd)
        h = hidden[:, -1:] + attn.o_proj(out.reshape(b, 1, -1).contiguous())  # (B, 1, D)
        h = h + layer.mlp(layer.post_attention_layernorm(h))
        return bb.norm(h)[:, 0]  # (B, D)

    def heads(self, e_t: torch.Tensor) -> dict[str, torch.Tensor | None]:
        if not self.config.is_dual:
            return {"waypoints": self.head(e_t), "alpha": None, "logits": None, "e_t": e_t}
        logits = self.router(e_t)  # (B, 2)
        alpha = logits.softmax(dim=-1)
        w_seek, w_follow = self.seek_head(e_t), self.follow_head(e_t)  # (B, M, 3) each
        w = alpha[:, SEEK, None, None] * w_seek + alpha[:, FOLLOW, None, None] * w_follow
        return {"waypoints": w, "alpha": alpha, "logits": logits, "e_t": e_t}

    def forward_pixels(self, dino_pixels: torch.Tensor, siglip_pixels: torch.Tensor, input_ids: torch.Tensor,
                       attention_mask: torch.Tensor | None = None,
                       history_mask: torch.Tensor | None = None,
                       patch_hidden: bool = False) -> dict[str, torch.Tensor | None]:
        """Whole windows from pixels: dino_pixels, siglip_pixels (B, T, 3, S, S), oldest first."""
        b, t = dino_pixels.shape[:2]
        fine, coarse = self.encode_frames(dino_pixels.flatten(0, 1), siglip_pixels.flatten(0, 1))
        fine = fine.view(b, t, *fine.shape[1:])[:, -1]  # (B, 64, C)
        coarse = coarse.view(b, t, *coarse.shape[1:])[:, :-1]  # (B, T-1, 4, C)
        return self.forward_tokens(fine, coarse, input_ids, attention_mask, history_mask, patch_hidden=patch_hidden)

    # ------------------------------------------------------------------ losses
    def forward(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        """Training forward (lerobot style) -> (loss, loss_dict).

        batch: either "fine" (B, 64, C) + "coarse" (B, 31, 4, C) or "dino_pixels" + "siglip_pixels"
        (B, T, 3, S, S); "input_ids" (B, L), optional "attention_mask" (B, L), "history_mask" (B, 31);
        "waypoints" (B, M, 3) METRIC targets (divided by waypoint_scale here), "waypoint_mask" (B, M)
        or (B, M, 3); "stage" (B,) long z_T, needed by dual-td.
        """
        args = (batch["input_ids"], batch.get("attention_mask"), batch.get("history_mask"))
        patches = self.config.target_patch_weight > 0 and "target_patch" in batch
        if "fine" in batch:
            out = self.forward_tokens(batch["fine"], batch["coarse"], *args, patch_hidden=patches)
        else:
            out = self.forward_pixels(batch["dino_pixels"], batch["siglip_pixels"], *args, patch_hidden=patches)
        target = batch["waypoints"] / self.waypoint_scale.to(batch["waypoints"].dtype)
        l_wp = masked_waypoint_mse(out["waypoints"], target, batch["waypoint_mask"])
        loss_dict = {"l_wp": float(l_wp.detach())}
        if self.config.head == "dual-td":
            if "stage" not in batch:
                raise KeyError("dual-td needs batch['stage'] (B,) long: z_T, 0 = seek, 1 = follow")
            ce = F.cross_entropy(out["logits"], batch["stage"].long())
            loss = self.config.beta_nav * l_wp + ce
            loss_dict["ce"] = float(ce.detach())
        else:
            loss = l_wp
        loss_dict["paper_loss"] = float(loss.detach())  # model.md "Losses", before our auxiliary terms
        if self.config.aux_heads and "target_visible" in batch:
            aux, accs = self.aux_loss(out["e_t"], batch)
            loss = loss + self.config.aux_weight * aux
            loss_dict["aux"] = float(aux.detach())
            loss_dict.update(accs)
        if self.config.memory_bins and "memory_bearing_bin" in batch:
            mem, accs = self.memory_loss(out["e_t"], batch)
            loss = loss + self.config.memory_weight * mem
            loss_dict["mem"] = float(mem.detach())
            loss_dict.update(accs)
        if patches:
            patch, accs = self.target_patch_loss(out["patch_hidden"], batch["target_patch"])
            loss = loss + self.config.target_patch_weight * patch
            loss_dict["patch"] = float(patch.detach())
            loss_dict.update(accs)
        loss_dict["loss"] = float(loss.detach())
        return loss, loss_dict

    AUX_NAMES = ("visible", "bearing", "distance")
    MEMORY_NAMES = ("memory_bearing", "memory_distance")
    PATCH_FIELDS = ("aux_patch_recall", "aux_patch_precision")

    def aux_loss(self, e_t: torch.Tensor, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        """Mean CE of the three auxiliary heads, and each head's accuracy ("aux_visible_acc", ...);
        labels "target_visible" (B,) and the bins "target_bearing_bin", "target_distance_bin" (B,) long,
        invalid = the last class."""
        labels = (batch["target_visible"], batch["target_bearing_bin"], batch["target_distance_bin"])
        return _grouped_ce(self.aux_head(e_t), self.aux_sizes(), labels, self.AUX_NAMES)

    def memory_loss(self, e_t: torch.Tensor, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        """Mean CE of the memory head's two parts and their accuracies ("aux_memory_bearing_acc", ...);
        labels "memory_bearing_bin" and "memory_distance_bin" (B,) long, invalid = the last class."""
        labels = (batch["memory_bearing_bin"], batch["memory_distance_bin"])
        return _grouped_ce(self.memory_head(e_t), self.memory_sizes(), labels, self.MEMORY_NAMES)

    def target_patch_loss(self, patch_hidden: torch.Tensor,
                          target: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
        """Mean binary cross-entropy of the target-patch head over the current frame's fine tokens
        against ``target`` (B, 64), 1 = the patch shows the target; its recall and precision at 0.5
        (PATCH_FIELDS, each left out when the batch has no true, or no predicted, target patch)."""
        logits = self.target_patch_head(patch_hidden)[..., 0]                      # (B, 64)
        target = target.to(logits.dtype)
        loss = F.binary_cross_entropy_with_logits(logits, target)
        pred = logits.detach() > 0
        true = target > 0.5
        hit = float((pred & true).sum())
        n_true, n_pred = float(true.sum()), float(pred.sum())
        recall, precision = self.PATCH_FIELDS
        return loss, {**({recall: hit / n_true} if n_true else {}), **({precision: hit / n_pred} if n_pred else {})}

    def materialize(self, device: str | torch.device = "cpu") -> "SeekFollowVLA":
        """A model built on the meta device -> uninitialised storage on `device` (no random init, no copy).

        Every parameter and persistent buffer must be loaded afterwards (load_state_dict);
        the non-persistent buffers (rotary frequencies, SigLIP position ids, waypoint scale) are
        recomputed here from small twins of their modules, built from the same sub-model configs.
        """
        self.to_empty(device=device)
        with torch.device(device):
            for module in self.modules():
                names = getattr(module, "_non_persistent_buffers_set", set())
                if not names:
                    continue
                if module is self:
                    twin = {"waypoint_scale": torch.tensor(self.config.waypoint_scale, dtype=torch.float32)}
                elif hasattr(module, "config"):
                    made = type(module)(module.config)  # DINOv3 / Qwen3 rope, SigLIP embeddings
                    twin = {n: getattr(made, n) for n in names}
                else:
                    raise RuntimeError(f"cannot rebuild non-persistent buffers {sorted(names)} of "
                                       f"{type(module).__name__}: build the model on the device instead")
                for n in names:
                    getattr(module, n).copy_(twin[n])
        return self

    def metric_waypoints(self, waypoints: torch.Tensor) -> torch.Tensor:
        """tanh units (B, M, 3) -> metres / radians in the robot frame at t."""
        return waypoints * self.waypoint_scale.to(waypoints.dtype)
