"""Expert and random-policy figures on the UESF test episodes (prints figures; not a test).

    python benchmarks/bench_expert.py                 # 100 episodes per setting, both policies
    python benchmarks/bench_expert.py --episodes 20 --settings single --policies expert
    python benchmarks/bench_expert.py --settings multi --policies expert --partial outputs/multi.jsonl

For each (setting, policy) it runs the first N test episodes in-process with
rendering off (both policies are blind or privileged), prints the paper-style
row, the episode count, the TSR 95% interval, seek collisions and the
throughput (episodes/s, control steps/s, mean episode build time), and writes
everything to --json (default outputs/bench_expert.json).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from uesf_sim_bridge.cli.bench import BenchConfig, make_policy, run_episode  # noqa: E402
from uesf_sim_bridge.task import episodes as ep  # noqa: E402
from uesf_sim_bridge.task.metrics import aggregate, format_row, table_header  # noqa: E402


def run_one(setting: str, policy_name: str, n: int, start: int, partial: Path | None = None) -> dict:
    from tqdm import tqdm
    policy = make_policy(policy_name)
    opts = BenchConfig()
    t_gen = time.perf_counter()
    specs = ep.episode_list("test", setting, n, start=start)
    gen_s = time.perf_counter() - t_gen
    results, t0 = [], time.perf_counter()
    bar = tqdm(specs, desc=f"{setting}/{policy_name}", unit="ep")
    for spec in bar:
        results.append(run_episode(spec, policy, opts))
        if partial is not None:   # one JSON line per finished episode: a long run can be read early
            with partial.open("a", encoding="utf-8") as f:
                f.write(json.dumps({"setting": setting, "policy": policy_name, **results[-1]}) + "\n")
        done = len(results)
        bar.set_postfix(tsr=f"{sum(r['success'] for r in results) / done:.2f}",
                        eps=f"{done / (time.perf_counter() - t0):.2f}/s")
    wall = time.perf_counter() - t0
    agg = aggregate(results)
    steps = sum(r["steps"] for r in results)
    agg.update(setting=setting, policy=policy_name, wall_s=round(wall, 1),
               episodes_per_s=round(n / wall, 3), steps_per_s=round(steps / wall, 1),
               generate_s_per_episode=round(gen_s / n, 3),
               episode_list_digest=ep.list_digest(specs), per_episode=results)
    return agg


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--start", type=int, default=0)
    p.add_argument("--settings", nargs="+", default=["single", "multi"], choices=ep.SETTINGS)
    p.add_argument("--policies", nargs="+", default=["expert", "random"], choices=["expert", "random"])
    p.add_argument("--json", default="outputs/bench_expert.json")
    p.add_argument("--partial", help="append each finished episode's result to this JSONL file")
    args = p.parse_args(argv)
    rows = []
    for setting in args.settings:
        for policy in args.policies:
            agg = run_one(setting, policy, args.episodes, args.start,
                          Path(args.partial) if args.partial else None)
            rows.append(agg)
            lo, hi = agg["tsr_ci95"]
            print(f"{format_row(setting, policy, agg)}  n={agg['episodes']} "
                  f"TSR95%=[{lo:.2f},{hi:.2f}] seek_coll={agg['seek_collisions']:.2f} "
                  f"outcomes={agg['outcomes']} {agg['episodes_per_s']} ep/s "
                  f"{agg['steps_per_s']} steps/s gen {agg['generate_s_per_episode']} s/ep", flush=True)
    print(table_header())
    for agg in rows:
        print(format_row(agg["setting"], agg["policy"], agg))
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(rows, indent=2), encoding="utf-8")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
