"""`ros2 run uesf_sim_bridge make_episodes`: write a deterministic episode list as JSONL.

    make_episodes --split test --setting single --n 500 --out test_single.jsonl
    make_episodes --publish            # rewrite the published test manifest

Every episode comes from ``task.episodes.generate_episode(split, setting, index)``;
the printed list digest is ``task.episodes.list_digest`` of what was written.
Exit code 2 on a bad ``--out`` (a folder, below a file, not writable).

Plain Python; no rclpy.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tqdm import tqdm

from ..task.episodes import (
    EPISODE_VERSION,
    MANIFEST_PATH,
    PUBLISHED_N,
    SETTINGS,
    SPLITS,
    EpisodeError,
    generate_episode,
    list_digest,
    publish_manifest,
    write_jsonl,
)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="make_episodes",
                                description="Write a deterministic UESF episode list as JSONL.")
    p.add_argument("--split", choices=SPLITS, default="test")
    p.add_argument("--setting", choices=SETTINGS, default="single")
    p.add_argument("--n", type=int, default=PUBLISHED_N, help="number of episodes")
    p.add_argument("--start", type=int, default=0, help="first episode index")
    p.add_argument("--out", help="output JSONL file (one EpisodeSpec per line)")
    p.add_argument("--publish", action="store_true",
                   help=f"rewrite the published test manifest ({MANIFEST_PATH.name}) for --n episodes "
                        "per setting (after a change of EPISODE_VERSION)")
    args = p.parse_args(argv)
    if args.n < 1 or args.start < 0:
        p.error("--n must be >= 1 and --start >= 0")
    if args.publish:
        m = publish_manifest(args.n)
        print(f"wrote {MANIFEST_PATH} (version {m['version']}, "
              + ", ".join(f"{k} digest {v['digest']}" for k, v in m["lists"].items()) + ")")
        return 0
    if not args.out:
        p.error("--out FILE is required (or --publish)")
    if Path(args.out).is_dir() or any(q.is_file() for q in Path(args.out).parents):
        print(f"make_episodes: --out {args.out} is a directory or below a file: give a file path", file=sys.stderr)
        return 2
    try:
        specs = [generate_episode(args.split, args.setting, i)
                 for i in tqdm(range(args.start, args.start + args.n), desc="episodes", unit="ep")]
    except EpisodeError as exc:
        print(f"make_episodes: {exc}", file=sys.stderr)
        return 2
    try:
        write_jsonl(specs, args.out)
    except OSError as exc:
        print(f"make_episodes: cannot write --out {args.out} ({exc.strerror}): give a file path in a writable "
              "folder", file=sys.stderr)
        return 2
    print(f"wrote {len(specs)} episodes to {args.out} (version {EPISODE_VERSION}, "
          f"list digest {list_digest(specs)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
