# shellcheck shell=bash
# Sourced by the training pipelines (scripts/train_*.sh): the environment and the helpers that
# make every stage resumable.  Before sourcing, set PIPELINE to the name the stage lines carry.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
cd "$root"
set +u   # colcon's setup.bash reads unset variables (COLCON_TRACE)
# shellcheck disable=SC1091
source .venv/bin/activate && source ros2_ws/install/setup.bash
set -u
export MUJOCO_GL=${MUJOCO_GL:-egl} OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
PIPELINE=${PIPELINE:-pipeline}

stage() { printf '\n[%s] %s  (%s)\n' "$PIPELINE" "$*" "$(date -u +%H:%M:%S)"; }

# finished STATE_JSON STEPS: the saved state of a run (perception's or train's) has reached STEPS
# steps, or the run stopped early on its patience
finished() {
  [ -f "$1" ] && python - "$1" "$2" <<'PY'
import json, sys
saved = json.load(open(sys.argv[1]))
state = saved.get("state", saved)
sys.exit(0 if state["step"] >= int(sys.argv[2]) or state.get("stopped") == "patience" else 1)
PY
}

# train_perception OUT STEPS [args...]: perception pretraining of the tiny towers (dual-td checkpoint),
# resumed from OUT/last; skipped once finished.  The caller passes --data, --val and --threads.
train_perception() {
  local out=$1 steps=$2; shift 2
  local state="$out/last/state.json"
  if finished "$state" "$steps"; then echo "[$PIPELINE] $out: done ($steps steps)"; return; fi
  local resume=(); [ -f "$state" ] && resume=(--resume)
  python -m uesf_policy_node.training.perception "$@" --out "$out" --head dual-td --steps "$steps" \
    --no-progress "${resume[@]}"
}

# train_policy OUT STEPS INIT [args...]: the tiny policy (head $HEAD, default dual-td) on cached
# tokens with the best recipe's flags (docs/training.md), from INIT's weights, or resumed from
# OUT/last; skipped once finished.  The caller passes --data, --val and --threads (and
# --convert-head when INIT has another head).
train_policy() {
  local out=$1 steps=$2 init=$3; shift 3
  local state="$out/last/trainer_state.json"
  if finished "$state" "$steps"; then echo "[$PIPELINE] $out: done ($steps steps)"; return; fi
  local from=(--init "$init"); [ -f "$state" ] && from=(--resume)
  python -m uesf_policy_node.training.train --preset tiny --head "${HEAD:-dual-td}" --out "$out" \
    --steps "$steps" "${from[@]}" "$@" --freeze-vision --aux-heads --grid-pos-embed --lr 3e-4 --weight-decay 0.1 \
    --token-noise 0.3 --token-dropout 0.1 --history-dropout 0.3 --history-dropout-scope in-view \
    --chunk-len 1 --val-every 500 --val-batches 40 --patience 100 --no-progress
}

# round_train PREV OUT ROUND_DATA: an on-policy round's episodes (ROUND_DATA, made by PREV/last)
# are cached with the caller's `cache`, added to the caller's `data` and `repeat` arrays (twice
# per epoch) and OUT is trained on all of it from PREV/last for ROUND_STEPS steps
round_train() {
  local prev=$1 out=$2 round_data=$3
  cache "$round_data"
  data+=("$round_data"); repeat+=(2)
  train_policy "$out" "$ROUND_STEPS" "$prev/last" --data "${data[@]}" --data-repeat "${repeat[@]}" \
    --val "$VAL" --threads "$THREADS"
}

# bench_row JSON [bench args...]: one benchmark row, resumed from its partial results; skipped
# once JSON exists
bench_row() {
  local json=$1; shift
  if [ -f "$json" ]; then echo "[$PIPELINE] $json: done"; return; fi
  local resume=(); [ -f "$json.partial.jsonl" ] && resume=(--resume)
  python -m uesf_sim_bridge.cli.bench --split test "$@" --json "$json" --no-progress "${resume[@]}"
}
