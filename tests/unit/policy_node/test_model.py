"""SeekFollow-VLA model: every head on the tiny preset (real weights), grids, E_T, history mask, training API."""
from __future__ import annotations

import pytest
import torch

from uesf_policy_node.model.modeling_seekfollow import SeekFollowVLA, align_grid, grid_pool, tokens_to_grid
from uesf_policy_node.model.presets import make_config

HEADS = ("single", "dual-pa", "dual-td")
B, T, S = 2, 32, 128


@pytest.fixture(scope="module")
def models() -> dict[str, SeekFollowVLA]:
    out = {}
    for i, head in enumerate(HEADS):
        torch.manual_seed(i)
        out[head] = SeekFollowVLA(make_config("tiny", head)).eval()
    return out


def _inputs(seed=0, b=B, t=T):
    g = torch.Generator().manual_seed(seed)
    px = torch.randn(b, t, 3, S, S, generator=g)
    ids = torch.randint(3, 1000, (b, 12), generator=g)
    return px, px * 0.5, ids


# ---------------------------------------------------------------------------- grids
def test_tokens_to_grid_is_row_major():
    tokens = torch.arange(6.0).view(1, 6, 1)  # token i -> grid[i // 3, i % 3]
    grid = tokens_to_grid(tokens, 2, 3)
    assert grid.shape == (1, 1, 2, 3)
    assert grid[0, 0].tolist() == [[0, 1, 2], [3, 4, 5]]


def test_grid_pool_hand_made_grid():
    # 4 x 4 grid with channel 0 = row*4 + col, channel 1 = 1.
    grid = torch.stack([torch.arange(16.0).view(4, 4), torch.ones(4, 4)])[None]  # (1, 2, 4, 4)
    pooled = grid_pool(grid, 4)  # 2 x 2 quadrant means, row-major
    assert pooled.shape == (1, 4, 2)
    assert pooled[0, :, 0].tolist() == [2.5, 4.5, 10.5, 12.5]
    assert pooled[0, :, 1].tolist() == [1.0, 1.0, 1.0, 1.0]
    assert grid_pool(grid, 16)[0, :, 0].tolist() == list(range(16))  # identity at full size
    assert grid_pool(grid, 1)[0, 0, 0].item() == pytest.approx(7.5)
    with pytest.raises(ValueError):
        grid_pool(grid, 5)


def test_align_grid_shapes_and_values():
    g27 = torch.randn(2, 5, 27, 27)
    a = align_grid(g27, 24)
    assert a.shape == (2, 5, 24, 24)
    # Area resampling keeps the mean of a constant grid and stays within the input range.
    const = torch.full((1, 3, 9, 9), 2.0)
    assert torch.allclose(align_grid(const, 8), torch.full((1, 3, 8, 8), 2.0))
    assert torch.allclose(align_grid(torch.full((1, 1, 4, 4), 3.0), 8), torch.full((1, 1, 8, 8), 3.0))
    # A left-to-right ramp stays a left-to-right ramp (no transposition).
    ramp = torch.arange(9.0).view(1, 1, 1, 9).expand(1, 1, 9, 9)
    out = align_grid(ramp, 8)[0, 0]
    assert torch.all(out[:, 1:] > out[:, :-1]) and torch.allclose(out[0], out[-1])
    x = torch.randn(1, 2, 8, 8)
    assert align_grid(x, 8) is x


def test_vision_drops_cls_and_registers_and_aligns(models):
    m = models["single"]
    v = m.vision
    assert v.dino_prefix == 1 + m.config.dino_config["num_register_tokens"]
    assert (v.dino_grid, v.siglip_grid) == (8, 9)  # 128 px: patch 16 -> 8x8, patch 14 -> 9x9
    px = torch.randn(1, 3, S, S)
    with torch.no_grad():
        grid = v(px, px)
        dino = v.dino(pixel_values=px).last_hidden_state  # (1, 5 + 64, Cd)
    cd = v.dino.config.hidden_size
    assert grid.shape == (1, v.channels, 8, 8) and v.channels == cd + v.siglip.config.hidden_size
    assert torch.allclose(grid[:, :cd], tokens_to_grid(dino[:, v.dino_prefix:], 8, 8), atol=1e-6)


# ---------------------------------------------------------------------------- shapes
@pytest.mark.parametrize("head", HEADS)
def test_tiny_shapes_every_head(models, head):
    m = models[head]
    dino, siglip, ids = _inputs()
    with torch.no_grad():
        fine, coarse = m.encode_frames(dino[0], siglip[0])
        out = m.forward_pixels(dino, siglip, ids)
    c = m.vision.channels
    assert fine.shape == (T, 64, c) and coarse.shape == (T, 4, c)
    assert m.visual_tokens(fine[:1], coarse[None, :31]).shape == (1, 188, m.config.qwen3_config["hidden_size"])
    assert out["waypoints"].shape == (B, 10, 3)
    assert out["waypoints"].abs().max() <= 1.0  # tanh units
    assert out["e_t"].shape == (B, m.hidden_size)
    if head == "single":
        assert out["alpha"] is None and out["logits"] is None
    else:
        assert out["alpha"].shape == (B, 2)
        assert torch.allclose(out["alpha"].sum(-1), torch.ones(B))
        # W = a_seek W_seek + a_follow W_follow
        e = out["e_t"]
        expect = (out["alpha"][:, 0, None, None] * m.seek_head(e) + out["alpha"][:, 1, None, None] * m.follow_head(e))
        assert torch.allclose(out["waypoints"], expect, atol=1e-6)


def test_last_valid_position_with_right_padding(models):
    """E_T is taken at the last valid token: a padded batch row equals the same sample alone."""
    m = models["dual-td"]
    dino, siglip, ids = _inputs(seed=1)
    with torch.no_grad():
        fine, coarse = m.encode_frames(dino[0], siglip[0])
        f, c = fine[-1:], coarse[None, :-1]
        alone = m.forward_tokens(f, c, ids[:1, :7])
        padded_ids = torch.cat([ids[:1, :7], torch.zeros(1, 5, dtype=torch.long)], dim=1)
        mask = torch.tensor([[1] * 7 + [0] * 5])
        batch = m.forward_tokens(f.expand(2, -1, -1), c.expand(2, -1, -1, -1), torch.cat([padded_ids, ids[1:]]),
                                 torch.cat([mask, torch.ones(1, 12, dtype=torch.long)]))
    assert torch.allclose(batch["waypoints"][0], alone["waypoints"][0], atol=1e-5)
    assert torch.allclose(batch["alpha"][0], alone["alpha"][0], atol=1e-5)


def test_history_mask_hides_masked_frames(models):
    m = models["single"]
    dino, siglip, ids = _inputs(seed=2)
    with torch.no_grad():
        fine, coarse = m.encode_frames(dino[0], siglip[0])
        f, c = fine[-1:], coarse[None, :-1].clone()
        hmask = torch.ones(1, 31, dtype=torch.long)
        hmask[:, :10] = 0
        a = m.forward_tokens(f, c, ids[:1], torch.ones(1, 12, dtype=torch.long), hmask)["waypoints"]
        c2 = c.clone()
        c2[:, :10] = torch.randn_like(c2[:, :10]) * 5
        b = m.forward_tokens(f, c2, ids[:1], torch.ones(1, 12, dtype=torch.long), hmask)["waypoints"]
        c3 = c.clone()
        c3[:, 20] += 5
        d = m.forward_tokens(f, c3, ids[:1], torch.ones(1, 12, dtype=torch.long), hmask)["waypoints"]
    assert torch.allclose(a, b, atol=1e-5)  # masked frames changed: no effect
    assert not torch.allclose(a, d, atol=1e-4)  # an unmasked frame changed: effect


def test_window_tokens_gather_matches_pixels(models):
    """Trainer path: encode an episode's frames once, gather windows by index."""
    m = models["dual-pa"]
    g = torch.Generator().manual_seed(3)
    episode = torch.randn(40, 3, S, S, generator=g)
    ids = torch.randint(3, 1000, (2, 9), generator=g)
    index = torch.stack([torch.arange(0, 32), torch.arange(8, 40)])  # (2, 32) two windows
    with torch.no_grad():
        fine, coarse = m.encode_frames(episode, episode)
        f, c = m.window_tokens(fine, coarse, index)
        from_cache = m.forward_tokens(f, c, ids)
        direct = m.forward_pixels(episode[index], episode[index], ids)
    assert c.shape == (2, 31, 4, m.vision.channels)
    assert torch.allclose(from_cache["waypoints"], direct["waypoints"], atol=1e-5)


@pytest.mark.parametrize("head", HEADS)
def test_training_step_reaches_every_head(head):
    torch.manual_seed(0)
    m = SeekFollowVLA(make_config("tiny", head)).train()
    dino, siglip, ids = _inputs(seed=4, t=4)
    hist = torch.ones(B, 3, dtype=torch.long)
    batch = {"dino_pixels": dino[:, :4], "siglip_pixels": siglip[:, :4], "input_ids": ids,
             "history_mask": hist, "waypoints": torch.randn(B, 10, 3) * 0.3, "waypoint_mask": torch.ones(B, 10),
             "stage": torch.tensor([0, 1])}
    loss, logs = m(batch)
    assert torch.isfinite(loss) and logs["loss"] == pytest.approx(loss.item())
    loss.backward()
    names = ["projector.net.0.weight", "backbone.layers.0.mlp.down_proj.weight",
             "vision.dino.layer.0.mlp.up_proj.weight", "vision.siglip.vision_model.encoder.layers.0.mlp.fc1.weight"]
    names += ["head.net.5.weight"] if head == "single" else ["seek_head.net.5.weight", "follow_head.net.5.weight",
                                                              "router.net.4.weight"]
    params = dict(m.named_parameters())
    for n in names:
        assert params[n].grad is not None and params[n].grad.abs().sum() > 0, n
    assert ("ce" in logs) == (head == "dual-td")


def test_grid_pos_embed_marks_each_cell_and_survives_a_checkpoint(tmp_path):
    """With grid_pos_embed, the projected fine token of cell k carries fine_pos[k] and every history
    frame's coarse cell j carries coarse_pos[j]; the embedding is saved and reloaded with the checkpoint."""
    from uesf_policy_node.model.checkpoint import load_checkpoint, save_checkpoint
    from uesf_policy_node.model.presets import TINY_VOCAB_SIZE
    from uesf_policy_node.model.tokenization import train_tiny_tokenizer
    torch.manual_seed(0)
    m = SeekFollowVLA(make_config("tiny", "single")).eval()
    fine, coarse = torch.randn(1, 64, m.vision.channels), torch.randn(1, 31, 4, m.vision.channels)
    with torch.no_grad():
        plain = m.visual_tokens(fine, coarse)
        m.enable_grid_pos_embed()
        marked = m.visual_tokens(fine, coarse)
    assert m.config.grid_pos_embed and m.fine_pos.shape == (64, m.hidden_size)
    assert torch.allclose(marked[0, -64:] - plain[0, -64:], m.fine_pos.detach(), atol=1e-6)
    assert torch.allclose(marked[0, 4:8] - plain[0, 4:8], m.coarse_pos.detach(), atol=1e-6)
    save_checkpoint(m, train_tiny_tokenizer(TINY_VOCAB_SIZE), tmp_path / "ck")
    again, _, cfg = load_checkpoint(tmp_path / "ck", "cpu")
    assert cfg.grid_pos_embed and torch.equal(again.fine_pos, m.fine_pos)
    with torch.no_grad():
        assert torch.allclose(again.visual_tokens(fine, coarse), marked, atol=1e-6)


def _text_first(head="dual-td", patch_weight=0.5, seed=0) -> SeekFollowVLA:
    torch.manual_seed(seed)
    cfg = make_config("tiny", head)
    cfg.token_order, cfg.target_patch_weight = "text_then_visual", patch_weight
    return SeekFollowVLA(cfg).eval()


def test_text_first_order_pads_before_the_instruction_and_reads_e_t_after_the_patches():
    """text_then_visual: a right-padded batch row gives what the same sample gives alone (the runtime's
    unpadded call, and its last-position fast path), and every patch sees the instruction: changing a
    word changes the current frame's patch states, while under visual_then_text it cannot."""
    m = _text_first()
    c_dim = m.vision.channels
    g = torch.Generator().manual_seed(5)
    fine, coarse = torch.randn(2, 64, c_dim, generator=g), torch.randn(2, 31, 4, c_dim, generator=g)
    rows = [torch.tensor([5, 6, 7, 8, 9, 3]), torch.tensor([11, 12, 3])]
    ids, mask = torch.zeros(2, 6, dtype=torch.long), torch.zeros(2, 6, dtype=torch.long)
    for b, x in enumerate(rows):
        ids[b, :len(x)], mask[b, :len(x)] = x, 1
    with torch.no_grad():
        batch = m.forward_tokens(fine, coarse, ids, mask, patch_hidden=True)
        for b, x in enumerate(rows):
            alone = m.forward_tokens(fine[b:b + 1], coarse[b:b + 1], x[None], patch_hidden=True)
            fast = m.forward_tokens(fine[b:b + 1], coarse[b:b + 1], x[None], last_only=True)
            assert torch.allclose(batch["waypoints"][b], alone["waypoints"][0], atol=1e-5)
            assert torch.allclose(batch["alpha"][b], alone["alpha"][0], atol=1e-5)
            assert torch.allclose(batch["patch_hidden"][b], alone["patch_hidden"][0], atol=1e-5)
            assert torch.allclose(fast["waypoints"], alone["waypoints"], atol=1e-5)
        other = m.forward_tokens(fine[:1], coarse[:1], torch.tensor([[5, 6, 40, 8, 9, 3]]), patch_hidden=True)
        assert not torch.allclose(other["patch_hidden"], batch["patch_hidden"][:1], atol=1e-4)
        m.config.token_order = "visual_then_text"
        first = m.forward_tokens(fine[:1], coarse[:1], rows[0][None], patch_hidden=True)["patch_hidden"]
        second = m.forward_tokens(fine[:1], coarse[:1], torch.tensor([[5, 6, 40, 8, 9, 3]]),
                                  patch_hidden=True)["patch_hidden"]
    assert batch["patch_hidden"].shape == (2, 64, m.hidden_size)
    assert torch.equal(first, second)


def test_target_patch_head_learns_from_its_label_and_needs_the_text_first():
    m = _text_first(head="single").train()
    c_dim = m.vision.channels
    target = torch.zeros(2, 64)
    target[0, 27:29] = 1
    batch = {"fine": torch.randn(2, 64, c_dim), "coarse": torch.randn(2, 31, 4, c_dim),
             "input_ids": torch.tensor([[5, 6, 3], [7, 3, 0]]), "attention_mask": torch.tensor([[1, 1, 1], [1, 1, 0]]),
             "waypoints": torch.randn(2, 10, 3) * 0.3, "waypoint_mask": torch.ones(2, 10), "target_patch": target}
    loss, logs = m(batch)
    assert logs["patch"] > 0 and logs["loss"] == pytest.approx(logs["paper_loss"] + 0.5 * logs["patch"], rel=1e-5)
    assert 0.0 <= logs["aux_patch_recall"] <= 1.0 and set(logs) >= {"patch", "aux_patch_recall"}
    loss.backward()
    assert m.target_patch_head.weight.grad.abs().sum() > 0
    assert m.backbone.layers[0].mlp.down_proj.weight.grad.abs().sum() > 0
    without = {k: v for k, v in batch.items() if k != "target_patch"}     # unlabelled data: no patch term
    assert "patch" not in m(without)[1]
    cfg = make_config("tiny", "single")
    cfg.target_patch_weight = 0.5
    with pytest.raises(ValueError, match="text_then_visual"):
        cfg.__post_init__()
    with pytest.raises(ValueError, match="text_then_visual"):
        SeekFollowVLA(make_config("tiny", "single")).enable_target_patch_head()
