#!/usr/bin/env bash
# Regenerate the episode bags in bags/ with the shipped default checkpoint,
# through the real nodes (`ros2 run uesf_bringup sim --record`), then verify
# each with replay_check.  Run from anywhere:  bash bags/regenerate.sh
# Needed whenever the default checkpoint (or the policy code) changes: the
# bags store the checkpoint's sha256 and the tests refuse stale bags.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
# shellcheck disable=SC1091
set +u
source .venv/bin/activate && source ros2_ws/install/setup.bash
set -u
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-$((10 + $$ % 90))}

# Short episodes keep the bags small (< 30 MB together): the seek budget and
# following steps are cut from the spec's 500/200.
SEEK=${UESF_BAG_SEEK:-60}
FOLLOW=${UESF_BAG_FOLLOW:-20}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

run() {  # run NAME EPISODE [extra sim args...]
  local name=$1 episode=$2; shift 2
  ros2 run uesf_bringup sim --episodes "$episode" --record "$tmp/$name" \
    --seek-budget "$SEEK" --follow-steps "$FOLLOW" --log-dir "$tmp/logs_$name" "$@"
  rm -rf "bags/$name"
  mv "$tmp/$name/$episode" "bags/$name"
  ros2 run uesf_bringup replay_check "bags/$name"
}

run single test-single-0000
run multi test-multi-0000
# Camera dead for 1.5 s of sim time from t = 2 s: the node goes idle, stops, resumes.
run dropout test-single-0001 --camera-dropout 2:1.5
du -sh bags/single bags/multi bags/dropout
