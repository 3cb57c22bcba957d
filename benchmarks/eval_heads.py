"""The paper's Tables 1 and 2 on our benchmark: several policies x settings on the
test split, run as resumable chunks of `bench` in parallel, merged into one table.

    python benchmarks/eval_heads.py --policy dual-td=runs/i5-dual-td --policy single=runs/i5-single \\
        --policy dual-pa=runs/i5-dual-pa --episodes 100 --jobs 2 --out outputs/heads
    python benchmarks/eval_heads.py --out outputs/heads --tables-only      # merge what is there

With --trace every job also writes one CSV per episode (bench --trace) to
OUT/traces/NAME-SETTING, which benchmarks/routing_closed_loop.py turns into the
closed-loop routing figure.

Each job is `ros2 run uesf_sim_bridge bench --policy DIR --setting S --start I
--episodes CHUNK --json OUT/NAME-S-I.json`; a chunk whose JSON exists is not run
again, so an interrupted evaluation resumes.  Jobs are queued policy by policy
(chunk by chunk, every policy and setting in turn, so an evaluation cut short leaves
the same episodes done for all).  The table gives, per (setting, policy),
the episodes merged so far: TSR, CR, FR, SPL, n, the TSR 95% interval, found
rate and seek collisions (metrics.aggregate over the per-episode results).
--reference NAME=JSON adds rows from other runs (bench or bench_expert JSON).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from uesf_sim_bridge.task.metrics import aggregate, format_row, table_header

SETTINGS = ("single", "multi")


def _pair(text: str) -> tuple[str, str]:
    name, sep, value = text.partition("=")
    if not sep or not name or not value:
        raise argparse.ArgumentTypeError(f"expected NAME=PATH, got {text!r}")
    return name, value


def jobs_for(policies, settings, episodes: int, chunk: int, out: Path) -> list[tuple]:
    """Every (policy, setting, chunk) job, ordered chunk by chunk so that all
    policies have the same episodes done if the evaluation is cut short."""
    jobs = []
    for start in range(0, episodes, chunk):
        for setting in settings:
            for name, path in policies:
                n = min(chunk, episodes - start)
                jobs.append((name, path, setting, start, n, out / f"{name}-{setting}-{start:04d}.json"))
    return jobs


MODE = "seek-follow"   # set from --mode in main (one --out directory per mode)
TRACE = False          # --trace: every job writes bench --trace CSVs to OUT/traces/NAME-SETTING


def run_job(job) -> tuple[str, float, int]:
    name, path, setting, start, n, dest = job
    t0 = time.perf_counter()
    tmp = dest.with_suffix(".json.tmp")
    cmd = [sys.executable, "-m", "uesf_sim_bridge.cli.bench", "--policy", path, "--split", "test",
           "--setting", setting, "--start", str(start), "--episodes", str(n), "--json", str(tmp),
           "--mode", MODE, "--no-progress"]
    if TRACE:
        cmd += ["--trace", str(dest.parent / "traces" / f"{name}-{setting}")]
    log = dest.with_suffix(".log")
    with open(log, "w") as fh:
        rc = subprocess.call(cmd, stdout=fh, stderr=subprocess.STDOUT, env={**os.environ, "OMP_NUM_THREADS": "1"})
    if rc == 0 and tmp.is_file():
        tmp.replace(dest)
    return dest.name, time.perf_counter() - t0, rc


def _episodes(doc) -> list[dict]:
    if isinstance(doc, list):            # bench_expert.py writes a list of summaries
        return [e for d in doc for e in d["per_episode"]]
    return list(doc["per_episode"])


def merged(out: Path) -> dict[tuple[str, str], list[dict]]:
    """(setting, name) -> per-episode results of every finished chunk, by episode id."""
    rows: dict[tuple[str, str], dict[str, dict]] = {}
    for f in sorted(out.glob("*.json")):
        name, setting, _ = f.stem.rsplit("-", 2)
        for e in _episodes(json.loads(f.read_text())):
            rows.setdefault((setting, name), {})[e["episode_id"]] = e
    return {k: [v[i] for i in sorted(v)] for k, v in rows.items()}


def table(rows: dict[tuple[str, str], list[dict]], order: list[str]) -> str:
    """metrics.table_header / format_row (the paper's columns) with n, the TSR interval,
    the found rate and seek collisions appended."""
    head, rule = table_header().split("\n")
    lines = [head + " n | TSR 95% CI | found | seek coll. |", rule + " --- | --- | --- | --- |"]
    rank = {name: i for i, name in enumerate(order)}
    for (setting, name) in sorted(rows, key=lambda k: (SETTINGS.index(k[0]), rank.get(k[1], len(rank)), k[1])):
        a = aggregate(rows[(setting, name)])
        lo, hi = a["tsr_ci95"]
        lines.append(format_row(setting, name, a) + f" {a['episodes']} | [{lo:.2f}, {hi:.2f}] | "
                     f"{a['found_rate']:.2f} | {a['seek_collisions']:.2f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="eval_heads", description=__doc__.split("\n\n")[0])
    p.add_argument("--policy", type=_pair, action="append", default=[], metavar="NAME=DIR",
                   help="a policy for bench (checkpoint dir, expert, random, default)")
    p.add_argument("--reference", type=_pair, action="append", default=[], metavar="NAME=JSON",
                   help="rows from an existing bench / bench_expert JSON")
    p.add_argument("--settings", nargs="+", choices=SETTINGS, default=list(SETTINGS))
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--chunk", type=int, default=25, help="episodes per bench job")
    p.add_argument("--jobs", type=int, default=2, help="bench processes at once")
    p.add_argument("--out", type=Path, default=Path("outputs/heads"))
    p.add_argument("--tables-only", action="store_true", help="only merge the chunks already there")
    p.add_argument("--mode", choices=("seek-follow", "follow"), default="seek-follow",
                   help="bench --mode of every job (use one --out per mode)")
    p.add_argument("--trace", action="store_true",
                   help="each job also writes bench --trace CSVs to OUT/traces/NAME-SETTING (for "
                        "benchmarks/routing_closed_loop.py)")
    args = p.parse_args(argv)
    global MODE, TRACE
    MODE, TRACE = args.mode, args.trace
    if args.episodes < 1 or args.chunk < 1 or args.jobs < 1:
        p.error("--episodes, --chunk and --jobs must be >= 1")
    args.out.mkdir(parents=True, exist_ok=True)
    if not args.tables_only:
        todo = [j for j in jobs_for(args.policy, args.settings, args.episodes, args.chunk, args.out)
                if not j[-1].is_file()]
        print(f"eval_heads: {len(todo)} bench job(s) to run, {args.jobs} at a time -> {args.out}", flush=True)
        from tqdm import tqdm
        with ThreadPoolExecutor(args.jobs) as pool, tqdm(total=len(todo), unit="job") as bar:
            for name, secs, rc in pool.map(run_job, todo):
                bar.update(1)
                bar.write(f"{name}: {'ok' if rc == 0 else f'FAILED rc={rc} (see its .log)'} in {secs:.0f} s")
    rows = merged(args.out)
    for name, path in args.reference:
        doc = json.loads(Path(path).read_text())
        for e in _episodes(doc):
            rows.setdefault((e["setting"], name), []).append(e)
    print(table(rows, [n for n, _ in args.reference] + [n for n, _ in args.policy]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
