"""Batch-making throughput of `train --loader-workers N` (prints figures; not a test).

    python benchmarks/loader.py                          # makes a tiny 384 px gen_data dir (1 episode)
    python benchmarks/loader.py --data data/train384 --workers 0 1 2 4 --batches 12 [--uint8]

Times what the trainer does before each step (batches.BatchMaker: the batch's unique
frames decoded from PNG/JPEG, resized, normalised per tower, and the targets) for
`--workers` 0 (in the training process) and N (batches.BatchLoader: a DataLoader with N
persistent worker processes, LOADER_PREFETCH batches ahead each). The model is not run,
so the figure is the rate at which batches can be supplied, in windows per second; a
training step at that rate costs nothing to wait for. The first batch of each setting
(worker start-up) is not timed. Batches of --batch windows in chunks of --chunk-len
consecutive windows, as train's tiny/paper presets (22, 4). --uint8: the batches as
the workers of a GPU run make them (frames decoded and resized, left uint8; the
normalisation runs on the GPU, in BatchMaker.to_device, and is not timed here). The
settings are run in turn --rounds times and each one's median is printed (the load of
a shared machine moves).
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _make_data(out: Path, image_size: int, follow_steps: int, seek_budget: int) -> None:
    from uesf_sim_bridge.cli.gen_data import main
    t = time.perf_counter()
    rc = main(["--split", "train", "--setting", "single", "--episodes", "1", "--out", str(out), "--no-progress",
               "--image-size", str(image_size), "--follow-steps", str(follow_steps),
               "--seek-budget", str(seek_budget)])
    if rc != 0:
        sys.exit(f"loader: gen_data failed ({rc})")
    print(f"loader: made {out} ({image_size} px, 1 episode) in {time.perf_counter() - t:.0f} s", flush=True)


def _batches(lengths, batch: int, chunk_len: int, n: int):
    from uesf_policy_node.training.dataset import ChunkBatchSampler
    sampler = ChunkBatchSampler(lengths, batch, chunk_len, 1, seed=0)
    out, epoch = [], 0
    while len(out) < n:
        out += sampler.epoch(epoch)
        epoch += 1
    return out[:n]


def _time_setting(dataset, tokenizer, config, device, batches, n, uint8):
    """(seconds for batches[1:], frames made) with n loader workers (0: in this process)."""
    from uesf_policy_node.training.batches import BatchLoader, BatchMaker
    maker = BatchMaker(dataset, tokenizer, config, device)
    if uint8:
        maker.normalise_on_host = False              # host() leaves the frames uint8, as for a GPU
        maker.to_device = lambda made: made          # the GPU's normalisation: not timed
    loader = None
    if n:
        loader = BatchLoader({"train": maker}, n, device)
        loader.prefetch("train", batches)
        make = lambda s: loader.next("train", s)  # noqa: E731
    else:
        make = maker
    frames = 0
    try:
        make(batches[0])                 # not timed: worker start-up (fork) and first fill
        t = time.perf_counter()
        for samples in batches[1:]:
            frames += make(samples)[1]
        return time.perf_counter() - t, frames
    finally:
        if loader is not None:
            loader.close()


def measure(data: Path, workers: list[int], n_batches: int, batch: int, chunk_len: int, device: str,
            uint8: bool = False, rounds: int = 1):
    import torch

    from uesf_policy_node.model.presets import make_config
    from uesf_policy_node.model.tokenization import train_tiny_tokenizer
    from uesf_policy_node.training.dataset import ExpertDataset

    torch.set_num_threads(1)
    probe = ExpertDataset([data])
    size = probe.image_size[0]
    # The tiny preset's pre-processing at the data's size (resize is then a no-op, as in training,
    # which refuses data of another size than the model's); the towers' statistics are the presets'.
    config = make_config("tiny", "dual-td", image_size=size)
    tokenizer = train_tiny_tokenizer(config.qwen3_config["vocab_size"], seed=0)
    dataset = ExpertDataset([data], config.window, config.num_waypoints, config.history_stride)
    batches = _batches(dataset.lengths, batch, chunk_len, n_batches + 1)
    windows = sum(len(b) for b in batches[1:])
    times: dict[int, list[float]] = {n: [] for n in workers}
    frames = 0
    for _ in range(rounds):
        for n in workers:
            dt, frames = _time_setting(dataset, tokenizer, config, device, batches, n, uint8)
            times[n].append(dt)
    rows = []
    for n in workers:
        dt = float(np.median(times[n]))
        rows.append({"workers": n, "windows_per_s": windows / dt, "frames_per_s": frames / dt,
                     "s_per_batch": dt / n_batches, "frames_per_batch": frames / n_batches,
                     "rounds_s": times[n]})
    return size, rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="loader", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", default=None, help="a gen_data directory (default: make a tiny one)")
    p.add_argument("--image-size", type=int, default=384, help="size of the data made without --data")
    p.add_argument("--follow-steps", type=int, default=40, help="without --data: follow steps of the episode")
    p.add_argument("--seek-budget", type=int, default=160, help="without --data: seek budget of the episode")
    p.add_argument("--workers", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--batches", type=int, default=8, help="timed batches per setting")
    p.add_argument("--batch", type=int, default=22, help="windows per batch")
    p.add_argument("--chunk-len", type=int, default=4)
    p.add_argument("--device", default="cpu", help="cpu | cuda (the batches' destination)")
    p.add_argument("--uint8", action="store_true", help="the batches as a GPU run's workers make them (uint8)")
    p.add_argument("--rounds", type=int, default=3, help="runs of every setting (the median is printed)")
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="uesf-loader-bench-") as tmp:
        data = Path(a.data) if a.data else Path(tmp) / "data"
        if a.data is None:
            _make_data(data, a.image_size, a.follow_steps, a.seek_budget)
        size, rows = measure(data, a.workers, a.batches, a.batch, a.chunk_len, a.device, a.uint8, a.rounds)
    made = "uint8 frames (normalised on the GPU, not timed)" if a.uint8 else "normalised float32 frames"
    print(f"loader: {size} px, batches of {a.batch} windows (chunks of {a.chunk_len}) of {made}, {a.batches} timed "
          f"batches x {a.rounds} rounds (median), {os.cpu_count()} CPU cores, device {a.device}")
    print(f"{'workers':>7} {'windows/s':>10} {'frames/s':>9} {'s/batch':>8} {'frames/batch':>12}")
    for r in rows:
        print(f"{r['workers']:>7} {r['windows_per_s']:>10.1f} {r['frames_per_s']:>9.1f} {r['s_per_batch']:>8.2f} "
              f"{r['frames_per_batch']:>12.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
