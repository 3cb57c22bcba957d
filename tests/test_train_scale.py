"""train at scale on a real (tiny) expert dataset: gradient accumulation, --global-batch, gradient checkpointing."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from uesf_policy_node import train


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    """One short real expert episode (MuJoCo), as tests/test_train.py makes it."""
    from uesf_sim_bridge.gen_data import main
    out = tmp_path_factory.mktemp("scale") / "data"
    assert main(["--split", "train", "--setting", "single", "--episodes", "1", "--out", str(out),
                 "--no-progress", "--seek-budget", "70", "--follow-steps", "15"]) == 0
    return out


def _trainer(data_dir, out, batch, seed=0, **kw):
    """A tiny dual-td trainer without randomness in its forward: DINOv3's training-mode RoPE augmentation
    (a random rescale of the patch coordinates per forward call, transformers' default
    pos_embed_rescale=2.0) is switched off, the model has no dropout."""
    hp = train.HParams(lr=1e-3, batch=batch, chunk_len=4, warmup=0, weight_decay=0.01)
    trainer = train.Trainer(train.TrainConfig(preset="tiny", head="dual-td", data=[str(data_dir)], out=str(out),
                                              hp=hp, seed=seed, threads=1, progress=False, **kw))
    trainer.model.vision.dino.config.pos_embed_rescale = None
    return trainer


def _full_mask_seed(trainer, batch):
    """A seed whose first `batch` windows all have 10 valid waypoints (a mean of masked means is then
    exactly the mean over the whole batch)."""
    ep = trainer.train_set.episodes[0]
    for seed in range(50):
        trainer.sampler.seed = seed
        first = [s for b in trainer.sampler.epoch(0) for s in b][:batch]
        if all(ep.waypoint_mask[t].all() for _, t in first):
            return seed
    pytest.fail("no seed gives a first batch of full waypoint masks")


def _grads(model):
    return {n: p.grad.detach().clone() for n, p in model.named_parameters() if p.grad is not None}


def test_accumulating_two_batches_of_4_is_one_batch_of_8(data_dir, tmp_path):
    probe = _trainer(data_dir, tmp_path / "probe", 8)
    seed = _full_mask_seed(probe, 8)
    big = _trainer(data_dir, tmp_path / "big", 8, seed)
    acc = _trainer(data_dir, tmp_path / "acc", 4, seed, grad_accum=2)
    half = _trainer(data_dir, tmp_path / "half", 4, seed)
    assert (big.global_batch, acc.global_batch, acc.grad_accum) == (8, 8, 2)
    big_batch = big.sampler.epoch(0)[0]
    micro = acc.sampler.epoch(0)[:2]
    assert micro[0] + micro[1] == big_batch  # the same 8 windows
    m_big = big.train_step(big_batch)
    m_acc = acc.train_step(micro)
    half.train_step(micro[0])
    g_big, g_acc, g_half = _grads(big.model), _grads(acc.model), _grads(half.model)
    assert g_big.keys() == g_acc.keys()
    for k in g_big:
        torch.testing.assert_close(g_acc[k], g_big[k], rtol=1e-4, atol=1e-6, msg=k)
    # Not a vacuous check: one batch of 4 alone has another gradient.
    assert max(float((g_half[k] - g_big[k]).abs().max()) for k in g_big) > 1e-3
    assert m_acc["loss"] == pytest.approx(m_big["loss"], rel=1e-5)
    # The same AdamW update (lr 1e-3; Adam's first step is ~lr x sign(g), so 1 % of lr is a tight bound).
    for (name, a), b in zip(big.model.named_parameters(), acc.model.parameters()):
        torch.testing.assert_close(b.detach(), a.detach(), rtol=0, atol=1e-5, msg=name)


def test_global_batch_picks_the_accumulation_and_is_recorded(data_dir, tmp_path, capsys):
    out = tmp_path / "g"
    assert train.main(["--head", "single", "--data", str(data_dir), "--out", str(out), "--steps", "2",
                       "--batch", "4", "--global-batch", "8", "--threads", "1", "--no-progress", "--warmup", "0",
                       "--log-every", "1"]) == 0
    assert "train: global batch 8 = 4 per rank x 1 rank(s) x 2 accumulated" in capsys.readouterr().out
    meta = json.loads((out / "training.json").read_text())
    assert (meta["global_batch"], meta["grad_accum"], meta["world_size"]) == (8, 2, 1)
    assert meta["state"]["samples_seen"] == 2 * 8 and meta["state"]["batch_in_epoch"] == 4
    assert meta["steps_per_epoch"] == 70 // 4 // 2
    # A global batch the ranks and --batch cannot make: one line, exit 2.
    assert train.main(["--head", "single", "--data", str(data_dir), "--out", str(tmp_path / "bad"),
                       "--batch", "4", "--global-batch", "22", "--threads", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("train: --global-batch 22 is not a multiple of --batch 4") and "\n" not in err


def test_grad_checkpointing_gives_the_same_gradients(data_dir, tmp_path):
    plain = _trainer(data_dir, tmp_path / "p", 8)
    ckpt = _trainer(data_dir, tmp_path / "c", 8, grad_checkpointing=True)
    for part in (ckpt.model.backbone, ckpt.model.vision.dino, ckpt.model.vision.siglip):
        assert part.is_gradient_checkpointing
    assert not plain.model.backbone.is_gradient_checkpointing
    batch = plain.sampler.epoch(0)[0]
    m_plain, m_ckpt = plain.train_step(batch), ckpt.train_step(batch)
    assert m_ckpt["loss"] == pytest.approx(m_plain["loss"], rel=1e-6)
    g_plain, g_ckpt = _grads(plain.model), _grads(ckpt.model)
    for k in g_plain:
        np.testing.assert_allclose(g_ckpt[k].numpy(), g_plain[k].numpy(), rtol=1e-4, atol=1e-6, err_msg=k)
