"""`ros2 run uesf_bringup bag_recover BAG [--out DIR]`: make a killed or damaged bag readable again.

A recorder that was killed (SIGKILL, power loss) leaves a bag directory with an
MCAP file that has no summary section or footer and no metadata.yaml.  This tool
reads the file sequentially with the mcap library (it never seeks to the
missing summary), opens each chunk on its own (a chunk that does not
decompress, e.g. damaged zstd data, is skipped and reported; reading goes on
with the next one), stops at the first record that cannot be framed (a
truncated end) and writes a valid, closed bag: in place by default (the
original is kept as <name>.mcap.damaged; an interrupted run can simply be
rerun), or into --out.  It never deletes its input or a partial output.
Exit 0 on success, 2 when nothing could be recovered (one line says why).
Plain Python, no rclpy.
"""
from __future__ import annotations

import argparse
import sys

from .format import BagError
from .recovery import recover_bag


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bag_recover", description=__doc__.splitlines()[0])
    ap.add_argument("bag", help="bag directory (or its .mcap file)")
    ap.add_argument("--out", default=None,
                    help="write the recovered bag here instead of rewriting BAG in place")
    args = ap.parse_args(argv)
    try:
        report = recover_bag(args.bag, args.out)
    except BagError as exc:
        print(f"bag_recover: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        # Every step of the recovery is a rename or a new file, and the input is never deleted.
        print(f"bag_recover: interrupted: {args.bag} is untouched or kept as .damaged; run the same command "
              "again to finish", file=sys.stderr)
        return 130
    print(report.summary())
    return 0


if __name__ == "__main__":
    sys.exit(main())
