"""train at scale on a real (tiny) expert dataset: gradient accumulation, --global-batch, gradient checkpointing."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from helpers import make_expert_episode
from uesf_policy_node.training import train
from uesf_policy_node.training.optim import OptimConfig
from uesf_policy_node.training.trainer import TrainConfig, Trainer


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    """One short real expert episode (MuJoCo), as tests/unit/policy_node/test_train.py makes it."""
    return make_expert_episode(tmp_path_factory, "scale")


def _trainer(data_dir, out, batch, seed=0, **kw):
    """A tiny dual-td trainer without randomness in its forward: DINOv3's training-mode RoPE augmentation
    (a random rescale of the patch coordinates per forward call, transformers' default
    pos_embed_rescale=2.0) is switched off, the model has no dropout."""
    hp = OptimConfig(lr=1e-3, batch=batch, chunk_len=4, warmup=0, weight_decay=0.01)
    trainer = Trainer(TrainConfig(preset="tiny", head="dual-td", data=[str(data_dir)], out=str(out),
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


# --------------------------------------------------------------------------- FSDP under torchrun (2 CPU ranks, gloo)
FAST = ["--threads", "1", "--batch", "8", "--chunk-len", "4", "--no-progress", "--log-every", "1", "--lr", "1e-3",
        "--warmup", "2"]


def _torchrun(*args, timeout=300):
    import os
    import subprocess
    import sys
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "uesf_policy_node.training.train", *map(str, args)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def _losses(out, phase="train"):
    import csv
    with open(out / "metrics.csv", newline="") as fh:
        return [(int(r["step"]), float(r["loss"])) for r in csv.DictReader(fh) if r["phase"] == phase]


def _weights(directory):
    from safetensors.torch import load_file
    return load_file(str(directory / "model.safetensors"))


def _assert_same_weights(a_dir, b_dir, atol):
    a, b = _weights(a_dir), _weights(b_dir)
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_allclose(b[k].numpy(), a[k].numpy(), rtol=0, atol=atol, err_msg=k)


@pytest.mark.timeout(600)   # 4 torchrun launches of 2 ranks: ~160 s alone, more on a loaded machine
def test_fsdp_two_ranks_matches_ddp_saves_one_checkpoint_and_resumes(data_dir, tmp_path):
    """FSDP over 2 ranks, run as 2 steps and then 2 more with --resume, is the 4-step DDP run (losses,
    validation, the best and the last weights); it saves one ordinary checkpoint, and its state at
    step 2 also resumes under DDP to the same weights."""
    import shutil

    from uesf_policy_node.runtime import PolicyRuntime
    from uesf_policy_node.training.dataset import ExpertDataset
    # 3 validation batches over 2 ranks: under FSDP the rank with one batch runs an extra, uncounted forward.
    args = ["--head", "dual-td", "--data", data_dir, "--val", data_dir, "--val-every", "2", "--val-batches", "3",
            "--steps", "4", *FAST]
    ddp, fsdp, fsdp_then_ddp = tmp_path / "ddp", tmp_path / "fsdp", tmp_path / "fsdp_then_ddp"
    _torchrun(*args, "--out", ddp, "--strategy", "ddp")
    # DDP: batches sharded over the ranks, rank 0 saves.
    meta = json.loads((ddp / "training.json").read_text())
    assert (meta["strategy"], meta["world_size"], meta["state"]["step"]) == ("ddp", 2, 4)
    assert meta["state"]["samples_seen"] == 4 * 2 * 8
    proc = _torchrun(*args, "--out", fsdp, "--strategy", "fsdp", "--stop-after", "2")
    assert "train: global batch 16 = 8 per rank x 2 rank(s) x 1 accumulated" in proc.stdout
    assert [s for s, _ in _losses(fsdp)] == [1, 2]
    shutil.copytree(fsdp, fsdp_then_ddp)
    _torchrun(*args, "--out", fsdp, "--strategy", "fsdp", "--resume")
    curve_ddp, curve_fsdp = _losses(ddp), _losses(fsdp)
    assert [s for s, _ in curve_fsdp] == [1, 2, 3, 4] and curve_fsdp[-1][1] < curve_fsdp[0][1]
    np.testing.assert_allclose([x for _, x in curve_fsdp], [x for _, x in curve_ddp], rtol=1e-4)
    val_ddp, val_fsdp = _losses(ddp, "val"), _losses(fsdp, "val")
    assert [s for s, _ in val_fsdp] == [0, 2, 4]
    np.testing.assert_allclose([x for _, x in val_fsdp], [x for _, x in val_ddp], rtol=1e-4)
    _assert_same_weights(ddp, fsdp, atol=1e-5)
    _assert_same_weights(ddp / "last", fsdp / "last", atol=1e-5)
    meta = json.loads((fsdp / "training.json").read_text())
    assert (meta["strategy"], meta["world_size"], meta["global_batch"]) == ("fsdp", 2, 16)
    # One ordinary checkpoint directory, gathered on rank 0, that the runtime (and the node) loads.
    assert sorted(p.name for p in fsdp.glob("*.safetensors")) == ["model.safetensors"]
    rt = PolicyRuntime.from_checkpoint(fsdp)
    ep = ExpertDataset([data_dir]).episodes[0]
    rt.reset(ep.instruction)
    assert rt.step(ep.frame(0)).finite
    # The FSDP state of step 2 resumes under DDP too.
    _torchrun(*args, "--out", fsdp_then_ddp, "--strategy", "ddp", "--resume")
    _assert_same_weights(ddp / "last", fsdp_then_ddp / "last", atol=1e-5)


def test_fsdp_with_frozen_towers_reads_the_feature_cache(data_dir, tmp_path):
    """The paper configuration's path: towers frozen and sharded (never gathered), windows from the cache."""
    import shutil

    from uesf_policy_node.model.checkpoint import build_random_model, save_checkpoint
    from uesf_policy_node.runtime import PolicyRuntime
    from uesf_policy_node.training.feature_cache import main as cache_main
    data = tmp_path / "data"
    shutil.copytree(data_dir, data)
    init = tmp_path / "init"
    save_checkpoint(*build_random_model("tiny", "dual-td"), init)
    assert cache_main(["--checkpoint", str(init), "--data", str(data), "--no-progress"]) == 0
    out = tmp_path / "frozen"
    _torchrun("--head", "dual-td", "--data", data, "--steps", "2", *FAST, "--out", out, "--strategy", "fsdp",
              "--init", init, "--freeze-vision", "--chunk-len", "1")
    meta = json.loads((out / "training.json").read_text())
    assert meta["freeze_vision"] and meta["strategy"] == "fsdp" and meta["encoder_hash"]
    a, b = _weights(init), _weights(out)
    assert all(np.array_equal(a[k].numpy(), b[k].numpy()) for k in a if k.startswith("vision."))  # frozen
    assert any(not np.array_equal(a[k].numpy(), b[k].numpy()) for k in a if k.startswith("backbone."))
    assert PolicyRuntime.from_checkpoint(out).config.trained


def test_fsdp_in_one_process_is_refused_in_one_line(data_dir, tmp_path, capsys):
    assert train.main(["--head", "single", "--data", str(data_dir), "--out", str(tmp_path / "o"), "--strategy",
                       "fsdp", "--threads", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("train: --strategy fsdp shards the model over torchrun's ranks") and "\n" not in err


# --------------------------------------------------------------------------- data shards
def test_shards_from_separate_directories_merge_into_one_index(data_dir, tmp_path, capsys):
    """Two machines generate disjoint --start ranges into their own directories; the episode files
    copied into one directory and `gen_data --reindex` make one dataset (index, card, trainer)."""
    import shutil

    from uesf_policy_node.training.dataset import ExpertDataset
    from uesf_sim_bridge.cli.gen_data import main
    shard = tmp_path / "shard1"
    assert main(["--split", "train", "--setting", "single", "--episodes", "1", "--start", "1", "--out", str(shard),
                 "--no-progress", "--seek-budget", "40", "--follow-steps", "10"]) == 0
    merged = tmp_path / "merged"
    shutil.copytree(data_dir, merged)
    for f in (shard / "episodes").iterdir():
        shutil.copy2(f, merged / "episodes" / f.name)
    before = json.loads((merged / "index.json").read_text())
    assert [e["episode_id"] for e in before["episodes"]] == ["train-single-0000"]
    capsys.readouterr()
    assert main(["--reindex", str(merged)]) == 0
    assert "2 episodes" in capsys.readouterr().out
    index = json.loads((merged / "index.json").read_text())
    assert [e["episode_id"] for e in index["episodes"]] == ["train-single-0000", "train-single-0001"]
    card = json.loads((merged / "dataset.json").read_text())
    assert card["episodes"] == 2 and card["groups"]["train/single"]["episodes"] == 2
    assert len(ExpertDataset([merged]).episodes) == 2
    assert main(["--reindex", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("gen_data:") and "episodes/" in err and "\n" not in err
