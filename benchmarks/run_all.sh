#!/usr/bin/env bash
# Runs every benchmark and prints its figures (`make bench`). Each script can
# also be run on its own; see its --help and the doc it reports into.
# The last one (the expert and random policies on 100 test episodes of each
# setting) takes about 35 minutes on a 2-core CPU; BENCH_EPISODES=20 shortens it.
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=${MUJOCO_GL:-egl}
run() { echo; echo "=== $* ==="; "$@"; }
run python benchmarks/bench_policy_step.py
run python benchmarks/bench_world.py
run python benchmarks/first_frame.py
run python benchmarks/bench_node_rate.py
run python benchmarks/bench_bridge.py
run python benchmarks/bench_bags.py
run python benchmarks/bench_monitor.py
run python benchmarks/bench_expert.py --episodes "${BENCH_EPISODES:-100}"
