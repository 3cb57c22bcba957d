"""Where a checkpoint has learnt: validation L_wp split by stage and by target visibility.

    python -m uesf_policy_node.training.analysis --checkpoint runs/default-dual-td --train data/train --val data/val

For every validation window (or every ``--stride``-th) the model's masked
waypoint MSE (the training loss L_wp, in tanh units) is set beside the
image-blind per-stage baseline (the mean training waypoints of the window's
true stage), per group: seek / follow x target in view / not (the simulator's
``target_visible`` label of the current frame).  A ratio below 1 is what the
images taught; the shipped default's goal is <= 0.6 (docs/results.md).
Windows are read from the frozen towers' feature caches when they match the
checkpoint's encoder, else from pixels.

Open loop, the command the controller would send (v, omega from the look-ahead
waypoint, `controller.waypoints_to_velocity`) is compared with the one the
label's waypoints give, on the windows whose look-ahead waypoint is valid: R^2,
correlation and the standard deviations of both.  A policy that predicts the
mean turn whatever the frame shows has an omega std far below the label's and an
R^2 near 0, although its L_wp may sit below the baseline (docs/results.md).

Plain torch; no rclpy.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from ..controller import conversion_kwargs, waypoints_to_velocity
from ..model.checkpoint import CheckpointError, load_checkpoint
from ..model.modeling_seekfollow import masked_waypoint_mse
from ..training import dataset as ds

GROUPS = ("seek/hidden", "seek/visible", "follow/hidden", "follow/visible")


def _group(stage: int, visible: bool) -> str:
    return f"{'follow' if stage else 'seek'}/{'visible' if visible else 'hidden'}"


@torch.no_grad()
def loss_split(checkpoint, train_dirs, val_dirs, stride: int = 4, batch: int = 64) -> dict:
    from ..training.batches import BatchMaker, FeatureBatchMaker
    from ..training.feature_cache import encoder_hash
    model, tok, config = load_checkpoint(checkpoint, "cpu")
    model.eval()
    train = ds.ExpertDataset(train_dirs, config.window, config.num_waypoints, config.history_stride)
    val = ds.ExpertDataset(val_dirs, config.window, config.num_waypoints, config.history_stride)
    try:
        maker = FeatureBatchMaker(val, tok, config, "cpu", encoder_hash(model))
        source = "feature cache"
    except ds.DatasetError:
        maker = BatchMaker(val, tok, config, "cpu")
        source = "pixels"
    scale = torch.tensor(config.waypoint_scale, dtype=torch.float32)
    by_stage = torch.from_numpy(np.stack([ds.mean_waypoints(train, config.waypoint_scale, z)
                                          for z in (0, 1)]).astype(np.float32))          # (2, M, 3)
    samples = [(e, t) for e, ep in enumerate(val.episodes) for t in range(0, len(ep), stride)]
    sums = {g: [0.0, 0.0, 0] for g in GROUPS}       # model sq. error, baseline sq. error, valid entries
    commands = {g: [] for g in GROUPS}               # (v, omega) of the model, then of the label
    look = config.ctrl_lookahead
    kw = conversion_kwargs(config)   # the controller's conversion
    for i in range(0, len(samples), batch):
        chunk = samples[i:i + batch]
        b, _ = maker(chunk)
        if "fine" in b:
            out = model.forward_tokens(b["fine"], b["coarse"], b["input_ids"], b["attention_mask"])
        else:
            fine, coarse = model.encode_frames(b["dino"], b["siglip"])
            f, c = model.window_tokens(fine, coarse, b["frame_index"])
            out = model.forward_tokens(f, c, b["input_ids"], b["attention_mask"])
        target = b["waypoints"] / scale
        for k, (e, t) in enumerate(chunk):
            ep = val.episodes[e]
            stage = int(ep.stages[t])
            visible = bool(ep.labels["target_visible"][t]) if "target_visible" in ep.labels else False
            m = b["waypoint_mask"][k:k + 1]
            n = int(m.sum()) * 3
            if n == 0:
                continue
            if bool(b["waypoint_mask"][k].reshape(len(target[k]), -1)[look - 1].all()):
                pred = model.metric_waypoints(out["waypoints"][k]).numpy()
                commands[_group(stage, visible)].append(
                    (*waypoints_to_velocity(pred, **kw), *waypoints_to_velocity(b["waypoints"][k].numpy(), **kw)))
            g = sums[_group(stage, visible)]
            g[0] += float(masked_waypoint_mse(out["waypoints"][k:k + 1], target[k:k + 1], m)) * n
            g[1] += float(masked_waypoint_mse(by_stage[stage][None], target[k:k + 1], m)) * n
            g[2] += n
    rows = {}
    for g, (err, base, n) in sums.items():
        if n:
            rows[g] = {"entries": n, "l_wp": err / n, "stage_mean_baseline": base / n, "ratio": err / base}
    total = [sum(v[i] for v in sums.values()) for i in range(3)]
    rows["all"] = {"entries": total[2], "l_wp": total[0] / total[2], "stage_mean_baseline": total[1] / total[2],
                   "ratio": total[0] / total[1]}
    cmd = {g: command_agreement(np.array(c)) for g, c in commands.items() if len(c) >= 2}
    every = [c for g in GROUPS for c in commands[g]]
    if len(every) >= 2:
        cmd["all"] = command_agreement(np.array(every))
    return {"checkpoint": str(checkpoint), "source": source, "stride": stride, "windows": len(samples),
            "groups": rows, "commands": cmd}


def command_agreement(c: np.ndarray) -> dict:
    """(N, 4) rows (v, omega of the model, v, omega of the label) -> R^2, correlation, stds per component."""
    out = {"windows": int(len(c))}
    for i, name in enumerate(("v", "omega")):
        pred, label = c[:, i], c[:, i + 2]
        var = float(np.var(label))
        turns = np.std(pred) > 1e-12 and var > 0
        out[name] = {"r2": 1.0 - float(np.mean((pred - label) ** 2)) / var if var > 0 else float("nan"),
                     "corr": float(np.corrcoef(pred, label)[0, 1]) if turns else float("nan"),
                     "std_model": float(np.std(pred)), "std_label": float(np.std(label))}
    return out


def format_table(result: dict) -> str:
    lines = ["| windows | val L_wp | image-blind per-stage | ratio | entries |", "| --- | --- | --- | --- | --- |"]
    for g, r in result["groups"].items():
        lines.append(f"| {g} | {r['l_wp']:.4f} | {r['stage_mean_baseline']:.4f} | {r['ratio']:.2f} | {r['entries']} |")
    if result.get("commands"):
        lines += ["", "| windows (open loop) | R^2 v | R^2 omega | corr omega | std omega model / label [rad/s] | n |",
                  "| --- | --- | --- | --- | --- | --- |"]
        for g, r in result["commands"].items():
            o = r["omega"]
            lines.append(f"| {g} | {r['v']['r2']:.2f} | {o['r2']:.2f} | {o['corr']:.2f} | "
                         f"{o['std_model']:.2f} / {o['std_label']:.2f} | {r['windows']} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="analysis", description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--train", nargs="+", required=True, help="the training data (for the baseline)")
    p.add_argument("--val", nargs="+", required=True)
    p.add_argument("--stride", type=int, default=4, help="every N-th validation window")
    p.add_argument("--json", help="write the result here")
    args = p.parse_args(argv)
    if args.json and Path(args.json).is_dir():
        p.error(f"--json {args.json} is a directory: give a file name")
    torch.set_num_threads(1)
    try:
        result = loss_split(args.checkpoint, args.train, args.val, max(1, args.stride))
    except (CheckpointError, ds.DatasetError) as e:
        print(f"analysis: {e}", file=sys.stderr)
        return 2
    print(format_table(result))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(result, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
