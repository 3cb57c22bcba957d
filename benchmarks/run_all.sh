#!/usr/bin/env bash
# Runs every benchmark and prints its figures (`make bench`). Each script can
# also be run on its own; see its --help and the docs it reports into.
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=${MUJOCO_GL:-egl}
run() { echo; echo "=== $* ==="; "$@"; }
for script in bench_policy_step bench_world bench_node_rate bench_bridge bench_bags bench_expert; do
  if [ -f "benchmarks/$script.py" ]; then
    run python "benchmarks/$script.py"
  fi
done
