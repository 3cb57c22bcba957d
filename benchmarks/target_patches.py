"""How well a checkpoint's target-patch head (train --target-patch-weight) marks the described person's
patches on validation windows, against the simulator's labels, per setting.

    python benchmarks/target_patches.py --checkpoint runs/tv/s0 --val data/sf-val --stride 8

Per setting (single / multi, from the episode id), over every STRIDE-th window of each val
episode, with the head's logit > 0 as "target":
- recall: of the patches that show the target, the share it marks;
- precision: of the patches it marks, the share that show the target;
- on another person: of the patches it marks, the share that show someone else (a distractor).
Reads the feature caches of the checkpoint's encoder (training/feature_cache.py): the towers never run.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

BATCH = 22


def score(checkpoint: str | Path, val: list[str], stride: int = 8) -> dict[str, dict[str, float]]:
    """{setting: {"recall", "precision", "other_person", "target_patches", "windows"}} of the head."""
    from uesf_policy_node.model.checkpoint import load_checkpoint
    from uesf_policy_node.training.batches import FeatureBatchMaker
    from uesf_policy_node.training.dataset import ExpertDataset

    model, tok, cfg = load_checkpoint(checkpoint, "cpu")
    if not hasattr(model, "target_patch_head"):
        raise SystemExit(f"{checkpoint} has no target-patch head (trained without --target-patch-weight)")
    model.eval()
    encoder = json.loads((Path(checkpoint) / "training.json").read_text())["encoder_hash"]
    data = ExpertDataset(val, cfg.window, cfg.num_waypoints, cfg.history_stride)
    maker = FeatureBatchMaker(data, tok, cfg, "cpu", encoder)
    sums: dict[str, np.ndarray] = {}
    for e, ep in enumerate(data.episodes):
        setting = "multi" if "-multi-" in ep.episode_id else "single"
        samples = [(e, t) for t in range(0, len(ep), stride)]
        for i in range(0, len(samples), BATCH):
            part = samples[i:i + BATCH]
            batch, _ = maker(part)
            with torch.no_grad():
                out = model.forward_tokens(batch["fine"], batch["coarse"], batch["input_ids"],
                                           batch["attention_mask"], patch_hidden=True)
                marked = (model.target_patch_head(out["patch_hidden"])[..., 0] > 0).numpy()
            target = batch["target_patch"].numpy() > 0.5
            person = np.stack([ep.labels["patch_person"][t].reshape(-1) >= 0 for _, t in part])
            sums.setdefault(setting, np.zeros(5))
            sums[setting] += [(marked & target).sum(), target.sum(), marked.sum(), (marked & person & ~target).sum(),
                              len(part)]
    return {k: {"recall": hit / max(n_true, 1), "precision": hit / max(n_marked, 1),
                "other_person": other / max(n_marked, 1), "target_patches": int(n_true), "windows": int(n)}
            for k, (hit, n_true, n_marked, other, n) in sorted(sums.items())}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, help="a checkpoint trained with --target-patch-weight")
    p.add_argument("--val", nargs="+", required=True, help="labelled data directories, cached with its encoder")
    p.add_argument("--stride", type=int, default=8, help="every STRIDE-th window of each episode")
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    rows = score(a.checkpoint, a.val, a.stride)
    print("| val windows | recall | precision | marked patches on another person | target patches | windows |")
    print("| --- | --- | --- | --- | --- | --- |")
    for k, r in rows.items():
        print(f"| {k} | {r['recall']:.2f} | {r['precision']:.2f} | {r['other_person']:.2f} | {r['target_patches']} "
              f"| {r['windows']} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
