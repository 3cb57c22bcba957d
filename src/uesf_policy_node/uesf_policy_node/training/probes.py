"""Probes of what a policy's command comes from, open loop on recorded episodes.

    python -m uesf_policy_node.training.probes speed --data data/g11val
    python -m uesf_policy_node.training.probes copycat --checkpoint runs/q10 --data data/g11val
    python -m uesf_policy_node.training.probes frame --data data/g12 --val data/g12val

``speed``: where the teacher's speed comes from.  On the follow-phase steps
with the target in view in this frame and the one before, the speed of the
label (``controller.waypoints_to_velocity`` of its waypoints, what the policy
is trained to output) and of the executed command are fitted by least squares
against the target's distance d (the simulator's label, what one frame shows),
its speed away from the robot s (the change of its position between the two
frames, which one frame does not show), both, and the previous command (what a
window's history shows of the robot's own motion).  R^2 of each fit: a label
explained by the previous command but not by d is one a student can copy from
its history instead of reading it from the frame (model.md's copycat trap).

``copycat``: how much a checkpoint leans on its history.  Every ``--stride``-th
window with a full history and a valid look-ahead waypoint, once as recorded
and once with the history's coarse tokens replaced by the current frame's (a
robot that stood still); R^2 of the predicted command against the label's,
target in view and hidden.  Needs the frozen towers' feature cache.

``frame``: what one frame's frozen tokens say.  A small MLP (per-patch
LayerNorm + linear 320 -> 32, a learnt position per grid cell, 2048 -> 256 -> 4)
from the current frame's cached fine tokens alone to the label's (v, omega),
whether the target is in view, and its distance, trained ``--epochs`` on
``--data`` and scored on ``--val`` after each: R^2 of v and omega with the
target in view and hidden, the in-view accuracy, the distance MAE.  A bound on
what a policy without history reads from the frame (the towers' cache of the
data must exist: ``training.feature_cache``).

Plain numpy and torch; no rclpy.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from ..controller import conversion_kwargs, waypoints_to_velocity
from ..model.configuration_seekfollow import SeekFollowConfig
from ..training import dataset as ds


def _default_conversion() -> dict:
    """conversion_kwargs of a checkpoint config with the default controller fields (the probes
    that read no checkpoint; SeekFollowConfig itself needs a backbone to be built)."""
    import dataclasses
    import types
    defaults = {f.name: f.default for f in dataclasses.fields(SeekFollowConfig)
                if f.default is not dataclasses.MISSING}
    return conversion_kwargs(types.SimpleNamespace(**defaults))


def _r2(pred: np.ndarray, y: np.ndarray) -> float:
    var = float(np.var(y))
    return float("nan") if var == 0.0 else 1.0 - float(np.mean((pred - y) ** 2)) / var


def _fit_r2(x: np.ndarray, y: np.ndarray) -> float:
    a = np.column_stack([x, np.ones(len(y))])
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    return _r2(a @ coef, y)


def _need_labels(episode, names=("target_visible", "target_distance", "target_bearing")) -> None:
    missing = [n for n in names if n not in episode.labels]
    if missing:
        raise ds.DatasetError(f"{episode.path} has no simulator labels {missing}: regenerate it without "
                              "--no-labels")


def speed_sources(data_dirs, dt: float = 0.1) -> dict:
    """R^2 of the label's and the executed speed against d, s, d + s and the previous command."""
    data = ds.ExpertDataset(data_dirs)
    kw = _default_conversion()
    look = kw["lookahead"] - 1
    rows = []   # d, s, previous v, label v, executed v
    for e in data.episodes:
        _need_labels(e)
        vis, dist, bear = (np.asarray(e.labels[k]) for k in ("target_visible", "target_distance", "target_bearing"))
        p = e.poses[:-1]
        xy = p[:, :2] + dist[:, None] * np.column_stack([np.cos(p[:, 2] + bear), np.sin(p[:, 2] + bear)])
        for t in range(1, len(e.actions)):
            if not (e.stages[t] == 1 and vis[t] and vis[t - 1] and e.waypoint_mask[t][look]):
                continue
            away = xy[t] - p[t, :2]
            s = float((xy[t] - xy[t - 1]) @ away / max(float(np.linalg.norm(away)), 1e-6)) / dt
            label_v = waypoints_to_velocity(e.waypoints[t].astype(np.float64), **kw)[0]
            rows.append((dist[t], s, e.actions[t - 1][0], label_v, e.actions[t][0]))
    if len(rows) < 10:
        raise ds.DatasetError(f"only {len(rows)} follow steps with the target in view in two frames: too few")
    r = np.asarray(rows, dtype=np.float64)
    fits = {"distance": r[:, [0]], "target speed": r[:, [1]], "distance + target speed": r[:, [0, 1]],
            "previous command": r[:, [2]]}
    return {"steps": len(r),
            "target_speed_std": float(r[:, 1].std()),
            "distance_mean": float(r[:, 0].mean()),
            "label_v": {k: _fit_r2(x, r[:, 3]) for k, x in fits.items()},
            "executed_v": {k: _fit_r2(x, r[:, 4]) for k, x in fits.items()}}


def copycat(checkpoint, data_dirs, stride: int = 2, batch: int = 128, min_step: int | None = None) -> dict:
    """R^2 of the predicted (v, omega) with the recorded history and with a still one, on the windows
    from step ``min_step`` on (default: the first with a full history), and the mean |change| of the
    command between the two (0 where the history is all padding: a first step is still anyway)."""
    import torch

    from ..model.checkpoint import load_checkpoint
    from ..training.batches import FeatureBatchMaker
    from ..training.feature_cache import encoder_hash
    model, tok, cfg = load_checkpoint(checkpoint, "cpu")
    model.eval()
    data = ds.ExpertDataset(data_dirs, cfg.window, cfg.num_waypoints, cfg.history_stride)
    maker = FeatureBatchMaker(data, tok, cfg, "cpu", encoder_hash(model))   # DatasetError without a cache
    kw = conversion_kwargs(cfg)
    first = (cfg.window - 1) * cfg.history_stride if min_step is None else int(min_step)
    samples = [(k, t) for k, e in enumerate(data.episodes) for t in range(first, len(e.actions), max(1, stride))
               if e.waypoint_mask[t][cfg.ctrl_lookahead - 1]]
    if not samples:
        raise ds.DatasetError(f"no window from step {first} on with a valid look-ahead waypoint (episodes of "
                              f"{max(len(e.actions) for e in data.episodes)} steps)")
    for k in sorted({k for k, _ in samples}):
        _need_labels(data.episodes[k], ("target_visible",))
    vis = np.array([bool(data.episodes[k].labels["target_visible"][t]) for k, t in samples])
    label = np.array([waypoints_to_velocity(data.episodes[k].waypoints[t].astype(np.float64), **kw)
                      for k, t in samples])
    pred = {}
    with torch.inference_mode():
        for name in ("recorded", "still"):
            out = []
            for i in range(0, len(samples), batch):
                chunk = samples[i:i + batch]
                b, _ = maker(chunk)
                coarse = b["coarse"]
                if name == "still":
                    now = np.stack([maker.coarse[k][t] for k, t in chunk]).astype(np.float32)
                    coarse = torch.from_numpy(now)[:, None].expand_as(coarse).contiguous()
                o = model.forward_tokens(b["fine"], coarse, b["input_ids"], b["attention_mask"])
                out += [waypoints_to_velocity(model.metric_waypoints(w).numpy().astype(np.float64), **kw)
                        for w in o["waypoints"]]
            pred[name] = np.asarray(out)
    result = {"windows": len(samples), "in_view": int(vis.sum()), "first_step": first,
              "mean_abs_change": np.abs(pred["recorded"] - pred["still"]).mean(axis=0).tolist()}
    for group, m in (("in_view", vis), ("hidden", ~vis)):
        if m.sum() < 2:
            continue
        result[group + "_r2"] = {name: {"v": _r2(p[m, 0], label[m, 0]), "omega": _r2(p[m, 1], label[m, 1])}
                                 for name, p in pred.items()}
    return result


def _frame_samples(data_dirs):
    from ..training.feature_cache import features_path
    data = ds.ExpertDataset(data_dirs)
    kw = _default_conversion()
    fine, y, vis, dist = [], [], [], []
    for k, e in enumerate(data.episodes):
        _need_labels(e, ("target_visible", "target_distance"))
        path = features_path(data.directories[data.directory_index[k]], e.episode_id)
        if not path.is_file():
            raise ds.DatasetError(f"{path} missing: run `python -m uesf_policy_node.training.feature_cache "
                                  f"--checkpoint TOWERS --data {data.directories[data.directory_index[k]]}` first")
        tokens = np.load(path)["fine"]
        for t in range(len(e.actions)):
            if e.waypoint_mask[t][kw["lookahead"] - 1]:
                fine.append(tokens[t])
                y.append(waypoints_to_velocity(e.waypoints[t].astype(np.float64), **kw))
                vis.append(bool(e.labels["target_visible"][t]))
                dist.append(float(e.labels["target_distance"][t]))
    if len(fine) < 2:
        raise ds.DatasetError("fewer than 2 frames with a valid look-ahead waypoint")
    return (np.stack(fine), np.asarray(y, np.float32), np.asarray(vis), np.asarray(dist, np.float32))


def frame_probe(train_dirs, val_dirs, epochs: int = 4, batch: int = 256, seed: int = 0) -> dict:
    """Train the current-frame MLP (module doc) and score it on val after every epoch."""
    import torch
    from torch import nn
    torch.manual_seed(seed)
    tr = [torch.from_numpy(a) for a in _frame_samples(train_dirs)]
    va = [torch.from_numpy(a) for a in _frame_samples(val_dirs)]
    cells, width = tr[0].shape[1:]
    scale = tr[1].std(0).clamp(min=1e-3)

    class Probe(nn.Module):
        def __init__(self):
            super().__init__()
            self.patch = nn.Sequential(nn.LayerNorm(width), nn.Linear(width, 32), nn.GELU())
            self.pos = nn.Parameter(torch.zeros(cells, 32))
            self.mlp = nn.Sequential(nn.Linear(cells * 32, 256), nn.GELU(), nn.Dropout(0.1), nn.Linear(256, 4))

        def forward(self, x):
            return self.mlp((self.patch(x.float()) + self.pos).flatten(1))

    model = Probe()
    opt = torch.optim.AdamW(model.parameters(), 1e-3, weight_decay=0.05)

    def score() -> dict:
        model.eval()
        with torch.no_grad():
            o = torch.cat([model(va[0][i:i + 1024]) for i in range(0, len(va[0]), 1024)])
        model.train()
        pred, (y, vis, dist) = (o[:, :2] * scale).numpy(), (a.numpy() for a in va[1:])
        r = {"in_view_acc": float(((o[:, 2] > 0).numpy() == vis).mean())}
        if vis.any():
            r["distance_mae_m"] = float(np.abs(o[:, 3].numpy()[vis] - dist[vis]).mean())
        for group, m in (("in_view", vis), ("hidden", ~vis)):
            if m.sum() >= 2:
                r[group] = {"v": _r2(pred[m, 0], y[m, 0]), "omega": _r2(pred[m, 1], y[m, 1]), "n": int(m.sum())}
        return r

    curve = []
    n = len(tr[0])
    for epoch in range(epochs):
        for idx in torch.randperm(n).split(batch):
            o = model(tr[0][idx])
            y, vis, dist = tr[1][idx], tr[2][idx].float(), tr[3][idx]
            loss = ((o[:, :2] - y / scale) ** 2).mean() \
                + 0.2 * nn.functional.binary_cross_entropy_with_logits(o[:, 2], vis) \
                + 0.2 * (((o[:, 3] - dist) ** 2) * vis).sum() / vis.sum().clamp(min=1)
            opt.zero_grad()
            loss.backward()
            opt.step()
        curve.append({"epoch": epoch + 1, **score()})
    return {"train_frames": n, "val_frames": len(va[0]), "epochs": curve}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="probes", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="probe", required=True)
    sp = sub.add_parser("speed", help="what the teacher's speed is explained by")
    sp.add_argument("--data", nargs="+", required=True)
    cp = sub.add_parser("copycat", help="a checkpoint's command with its history and with a still one")
    cp.add_argument("--checkpoint", required=True)
    cp.add_argument("--data", nargs="+", required=True, help="data with the checkpoint's feature cache")
    cp.add_argument("--stride", type=int, default=2, help="every N-th window")
    fp = sub.add_parser("frame", help="what one frame's frozen tokens say (an MLP on the cached tokens)")
    fp.add_argument("--data", nargs="+", required=True, help="training data with its feature cache")
    fp.add_argument("--val", nargs="+", required=True)
    fp.add_argument("--epochs", type=int, default=4)
    for q in (sp, cp, fp):
        q.add_argument("--json", help="write the result here")
    args = p.parse_args(argv)
    from ..model.checkpoint import CheckpointError
    try:
        if args.probe == "speed":
            result = speed_sources(args.data)
        else:
            import torch
            torch.set_num_threads(1)
            if args.probe == "copycat":
                result = copycat(args.checkpoint, args.data, args.stride)
            else:
                result = frame_probe(args.data, args.val, max(1, args.epochs))
    except (CheckpointError, ds.DatasetError) as e:
        print(f"probes: {e}", file=sys.stderr)
        return 2
    print(json.dumps(result, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
