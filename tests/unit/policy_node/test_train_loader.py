"""train --loader-workers: batches made by DataLoader worker processes, on a real (tiny) expert dataset.

The loader's batches are the in-process ones bit for bit, in the same order (across a validation
inside an epoch and across --resume), and a bad episode file read in a worker ends as one line.
"""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from helpers import make_expert_episode
from uesf_policy_node.training import dataset as ds
from uesf_policy_node.training import train
from uesf_policy_node.training.batches import BatchLoader, LoaderBatchMaker
from uesf_policy_node.training.optim import OptimConfig
from uesf_policy_node.training.trainer import TrainConfig, Trainer

FAST = ["--threads", "1", "--batch", "8", "--chunk-len", "4", "--no-progress", "--log-every", "1", "--lr", "1e-3",
        "--warmup", "0"]


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    """One short real expert episode (MuJoCo), as tests/unit/policy_node/test_train.py makes it."""
    return make_expert_episode(tmp_path_factory, "loader")


def _assert_same_batch(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, k
        assert torch.equal(a[k], b[k]), k


def test_loader_batches_equal_the_in_process_batches(data_dir, tmp_path):
    hp = OptimConfig(lr=1e-3, batch=8, chunk_len=4, warmup=0)
    trainer = Trainer(TrainConfig(preset="tiny", head="dual-td", data=[str(data_dir)],
                                  val=[str(data_dir)], out=str(tmp_path / "o"), hp=hp, threads=1,
                                  progress=False, loader_workers=2))
    assert isinstance(trainer.make_train, LoaderBatchMaker) and trainer.loader.workers == 2
    here_train, here_val = trainer.make_train.maker, trainer.make_val.maker   # the same makers, in-process
    batches = trainer.sampler.epoch(0)
    val = trainer._val_batches()[:2]
    try:
        trainer.make_train.prefetch(batches)
        for samples in batches[:3]:                      # the first steps
            made, n = trainer.make_train(samples)
            ref, n_ref = here_train(samples)
            assert n == n_ref and made["dino"].shape[0] == n
            _assert_same_batch(made, ref)
        trainer.make_val.prefetch(val)                   # a validation inside the epoch
        for samples in val:
            _assert_same_batch(trainer.make_val(samples)[0], here_val(samples)[0])
        made, _ = trainer.make_train(batches[3])         # training goes on at the batch it had reached
        _assert_same_batch(made, here_train(batches[3])[0])
        with pytest.raises(RuntimeError, match="did not announce"):
            trainer.make_train(batches[5])               # out of order: refused, never a wrong batch
    finally:
        trainer.loader.close()


def _weights(directory):
    from safetensors.torch import load_file
    return load_file(str(directory / "model.safetensors"))


def test_train_with_loader_workers_saves_a_checkpoint_and_resumes_in_order(data_dir, tmp_path, monkeypatch,
                                                                           capsys):
    from uesf_policy_node.runtime import PolicyRuntime
    from uesf_policy_node.training.dataset import ExpertDataset
    delivered = []
    real_next = BatchLoader.next

    def recording_next(self, name, samples):
        out = real_next(self, name, samples)
        delivered.append((name, [tuple(s) for s in samples]))
        return out

    monkeypatch.setattr(BatchLoader, "next", recording_next)
    args = ["--head", "dual-td", "--data", str(data_dir), "--steps", "4", "--loader-workers", "2", *FAST]
    out = tmp_path / "split"
    assert train.main([*args, "--out", str(out), "--stop-after", "2"]) == 0
    assert "train: batches made by 2 loader worker process(es) per rank" in capsys.readouterr().out
    assert train.main([*args, "--out", str(out), "--resume"]) == 0
    state = json.loads((out / "last" / "trainer_state.json").read_text())["state"]
    assert state["step"] == 4 and state["stopped"] == "steps"
    # The loader delivered the sampler's first 4 batches of epoch 0, in order, across the resume.
    sampler = ds.ChunkBatchSampler(ExpertDataset([data_dir]).lengths, 8, 4, 1, seed=0)
    assert delivered == [("train", [tuple(s) for s in b]) for b in sampler.epoch(0)[:4]]
    meta = json.loads((out / "training.json").read_text())
    assert meta["loader_workers"] == 2 and meta["state"]["step"] == 4
    # Weights of the in-process run of the same 4 steps (the training RNG stream is untouched).
    ref = tmp_path / "ref"
    assert train.main(["--head", "dual-td", "--data", str(data_dir), "--steps", "4", *FAST, "--out", str(ref)]) == 0
    a, b = _weights(ref / "last"), _weights(out / "last")
    for k in a:
        np.testing.assert_allclose(b[k].numpy(), a[k].numpy(), rtol=0, atol=1e-6, err_msg=k)
    rt = PolicyRuntime.from_checkpoint(out)
    ep = ExpertDataset([data_dir]).episodes[0]
    rt.reset(ep.instruction)
    assert rt.config.trained and rt.step(ep.frame(0)).finite


def test_a_corrupt_episode_read_in_a_worker_is_one_line(data_dir, tmp_path, capsys):
    """Every frame but the three the dataset checks at load (first, middle, last) no longer decodes:
    the dataset opens, and the first batch fails inside a worker."""
    data = tmp_path / "data"
    shutil.copytree(data_dir, data)
    npz = next((data / "episodes").glob("*.npz"))
    with np.load(npz, allow_pickle=False) as z:
        arrays = {k: z[k].copy() for k in z.files}
    off, fd = arrays["frame_offsets"], arrays["frame_data"]
    n = len(off) - 1
    for i in set(range(n)) - {0, n // 2, n - 1}:
        fd[off[i]:off[i + 1]] = 0
    with open(npz, "wb") as fh:
        np.savez(fh, **arrays)
    args = ["--head", "single", "--data", str(data), "--steps", "2", *FAST]
    lines = {}
    for workers in ("0", "2"):
        assert train.main([*args, "--out", str(tmp_path / f"w{workers}"), "--loader-workers", workers]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert "Traceback" not in "\n".join(err) and "worker" not in err[-1], err
        lines[workers] = err[-1]
    assert lines["2"].startswith(f"train: {npz}: frame ") and "does not decode" in lines["2"]
    assert lines["2"] == lines["0"]          # the same line as without workers
