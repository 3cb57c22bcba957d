"""The router of a dual-head policy in its own closed-loop rollouts (the paper's routing
figure, from the benchmark's traces instead of an open-loop replay of the teacher's episodes).

    ros2 run uesf_sim_bridge bench --policy runs/sf/s0/last --setting single --episodes 50 \\
        --trace outputs/heads-sf/traces/dual-td-single
    python benchmarks/routing_closed_loop.py outputs/heads-sf/traces/dual-td-single \\
        outputs/heads-sf/traces/dual-pa-single --png docs/figures/routing-closed-loop.png

Per trace directory (one CSV per episode, `bench --trace`, with the `p_follow` column):
- router accuracy: the share of steps whose larger router weight names the evaluator's
  stage (0 seek, 1 follow), over seek steps, follow steps and all;
- switch delay: steps from the evaluator's find (the first following step) to the first
  step with p_follow > 0.5, median over the episodes that found the target and switched
  ("never": found, but the router stayed on seek to the end);
- false switches: the share of seek steps with p_follow > 0.5.

The figure: left, p_follow over one episode with the true stage shaded; right, the
mean p_follow aligned on the find step, one line per directory.
"""
from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np


def read_trace(path: Path) -> dict[str, np.ndarray] | None:
    """stage (T,) int, p_follow (T,) float of one trace; None when it has no router weights."""
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows or "p_follow" not in rows[0]:
        raise ValueError(f"{path}: no p_follow column (a trace from before 2026-12-21 or not from bench --trace)")
    if any(r["p_follow"] == "" for r in rows):
        return None
    return {"stage": np.array([int(r["stage"]) for r in rows]),
            "p_follow": np.array([float(r["p_follow"]) for r in rows])}


def find_step(trace: dict[str, np.ndarray]) -> int | None:
    """The evaluator's find: the first following step of a trace, None if it never found the target."""
    follow = np.flatnonzero(trace["stage"] == 1)
    return int(follow[0]) if len(follow) else None


def summarise(traces: list[dict[str, np.ndarray]]) -> dict:
    stage = np.concatenate([t["stage"] for t in traces])
    pf = np.concatenate([t["p_follow"] for t in traces])
    pick = (pf > 0.5).astype(int)
    seek, follow = stage == 0, stage == 1
    finds = [find_step(t) for t in traces]
    delays, never = [], 0
    for t, found in zip(traces, finds):
        if found is None:
            continue
        after = np.flatnonzero(t["p_follow"][found:] > 0.5)
        if len(after):
            delays.append(int(after[0]))
        else:
            never += 1
    return {"episodes": len(traces), "steps": int(len(stage)),
            "found": sum(f is not None for f in finds),
            "acc_all": float((pick == stage).mean()),
            "acc_seek": float((pick[seek] == 0).mean()) if seek.any() else float("nan"),
            "acc_follow": float((pick[follow] == 1).mean()) if follow.any() else float("nan"),
            "false_switch": float((pf[seek] > 0.5).mean()) if seek.any() else float("nan"),
            "switch_delay_median": float(np.median(delays)) if delays else float("nan"),
            "switched": len(delays), "never_switched": never}


def aligned_mean(traces, before: int, after: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean p_follow (and the episode count) at steps -before..after-1 around each find."""
    lags = np.arange(-before, after)
    total, count = np.zeros(len(lags)), np.zeros(len(lags))
    for t in traces:
        found = find_step(t)
        if found is None:
            continue
        idx = found + lags
        ok = (idx >= 0) & (idx < len(t["stage"]))
        total[ok] += t["p_follow"][idx[ok]]
        count[ok] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        return lags, total / count, count


def plot(groups: dict[str, dict[str, dict]], png: Path, example: tuple[str, str], before: int, after: int) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 3.2), gridspec_kw={"width_ratios": [1.2, 1]})
    name, episode = example
    t = groups[name][episode]
    steps = np.arange(len(t["stage"]))
    ax0.fill_between(steps, 0, t["stage"], step="post", alpha=0.15, color="k", label="true stage (follow)")
    ax0.plot(steps, t["p_follow"], label="p_follow")
    ax0.axhline(0.5, color="grey", lw=0.6, ls=":")
    ax0.set_xlabel("control step (0.1 s)")
    ax0.set_ylabel("router weight of the follow head")
    ax0.set_ylim(-0.02, 1.02)
    ax0.set_title(f"{name}: {episode} (closed loop)", fontsize=9)
    ax0.legend(loc="center right", fontsize=8)
    for gname, traces in groups.items():
        lags, mean, count = aligned_mean(list(traces.values()), before, after)
        ax1.plot(lags, mean, label=f"{gname} ({int(count.max()) if len(count) else 0} found)")
    ax1.axvline(0, color="k", lw=0.6)
    ax1.axhline(0.5, color="grey", lw=0.6, ls=":")
    ax1.set_xlabel("steps from the find (the first following step)")
    ax1.set_ylabel("mean p_follow")
    ax1.set_ylim(-0.02, 1.02)
    ax1.set_title("aligned on the find, episodes that found the target", fontsize=9)
    ax1.legend(fontsize=8)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="routing_closed_loop", description=__doc__.split("\n\n")[0])
    p.add_argument("traces", nargs="+", type=Path, help="bench --trace directories of dual-head checkpoints")
    p.add_argument("--png", type=Path, help="write the figure here")
    p.add_argument("--episode", help="the episode of the left panel (default: the first of the first "
                                     "directory that found the target and kept following longest)")
    p.add_argument("--before", type=int, default=40, help="steps before the find in the aligned panel")
    p.add_argument("--after", type=int, default=120, help="steps after the find in the aligned panel")
    args = p.parse_args(argv)
    groups: dict[str, dict[str, dict]] = {}
    for d in args.traces:
        if not d.is_dir():
            p.error(f"{d} is not a directory of bench --trace CSVs")
        try:
            traces = {f.stem: read_trace(f) for f in sorted(d.glob("*.csv"))}
        except ValueError as e:
            p.error(str(e))
        kept = {k: v for k, v in traces.items() if v is not None}
        if not kept:
            p.error(f"{d}: no trace with router weights ({len(traces)} CSVs; a single-head policy has none)")
        groups[d.name] = kept
    print("| traces | episodes | found | router acc. (all / seek / follow) | false switch | switch delay "
          "(median steps) | never switched |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for name, traces in groups.items():
        s = summarise(list(traces.values()))
        print(f"| {name} | {s['episodes']} | {s['found']} | {s['acc_all']:.2f} / {s['acc_seek']:.2f} / "
              f"{s['acc_follow']:.2f} | {s['false_switch']:.2f} | {s['switch_delay_median']:.0f} "
              f"({s['switched']} switched) | {s['never_switched']} |")
    if args.png:
        first = next(iter(groups))
        if args.episode:
            owner = next((g for g, tr in groups.items() if args.episode in tr), None)
            if owner is None:
                p.error(f"--episode {args.episode}: in none of the directories")
            example = (owner, args.episode)
        else:
            episode = max(groups[first], key=lambda k: int((groups[first][k]["stage"] == 1).sum()))
            example = (first, episode)
        plot(groups, args.png, example, args.before, args.after)
        print(f"wrote {args.png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
