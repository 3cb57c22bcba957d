#!/usr/bin/env bash
# One command from nothing to the follow-only student of the best learnt recipe (docs/training.md,
# "The follow-only pipeline"; docs/reports/2026-12-21-braking-teacher.md):
#   1. follow-only teacher data (teacher-servo-b) with simulator labels, train and val
#   2. perception pretraining of the towers on single frames of that data
#   3. feature caches of every frame with the frozen towers
#   4. the policy (projector, backbone, memory and auxiliary heads) on the cached tokens
#   5. on-policy rounds: the last student drives new train episodes, the teacher labels them,
#      the data is aggregated (each round twice per epoch), training resumes from the last weights
#   6. the benchmark's follow-only row of the last student (first BENCH_EPISODES test episodes)
# Every stage resumes after an interruption: run the same command again.  gen_data skips the
# episodes already made, feature_cache the episodes already cached, perception and train continue
# from their saved state, bench from its partial results.  A finished stage is skipped.
#   bash scripts/train_follow.sh        # log: tee it; run it again after an interruption
# Scale with the environment variables below; the defaults are the sizes of runs/q30..q32's data.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
set +u   # colcon's setup.bash reads unset variables (COLCON_TRACE)
# shellcheck disable=SC1091
source .venv/bin/activate && source ros2_ws/install/setup.bash
set -u
export MUJOCO_GL=${MUJOCO_GL:-egl} OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}

DATA=${DATA:-data/follow}          # teacher episodes; round r goes to $DATA-r$r
VAL=${VAL:-data/follow-val}
RUNS=${RUNS:-runs/follow}          # perception, r0 (teacher data only), r1.. (after each round)
OUTPUTS=${OUTPUTS:-outputs/follow}
TEACHER=${TEACHER:-teacher-servo-b}
WORKERS=${WORKERS:-2}
THREADS=${THREADS:-2}              # training threads: run nothing CPU-bound beside it on 2 cores
TRAIN_EPISODES=${TRAIN_EPISODES:-300}
VAL_EPISODES=${VAL_EPISODES:-24}
ROUNDS=${ROUNDS:-2}
ROUND_EPISODES=${ROUND_EPISODES:-120}
PERCEPTION_STEPS=${PERCEPTION_STEPS:-2500}
POLICY_STEPS=${POLICY_STEPS:-3000}
ROUND_STEPS=${ROUND_STEPS:-1500}
BENCH_EPISODES=${BENCH_EPISODES:-100}
stage() { printf '\n[train_follow] %s  (%s)\n' "$*" "$(date -u +%H:%M:%S)"; }

gen() {
  python -m uesf_sim_bridge.cli.gen_data --teacher "$TEACHER" --mode follow --setting single \
    --workers "$WORKERS" --no-progress "$@"
}
cache() { python -m uesf_policy_node.training.feature_cache --checkpoint "$RUNS/perception" --data "$@" \
  --threads "$THREADS" --no-progress; }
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
# train OUT STEPS INIT [args...]: from INIT's weights, or resumed from OUT/last; skipped once finished
train() {
  local out=$1 steps=$2 init=$3; shift 3
  local state="$out/last/trainer_state.json"
  if finished "$state" "$steps"; then echo "[train_follow] $out: done ($steps steps)"; return; fi
  local from=(--init "$init"); [ -f "$state" ] && from=(--resume)
  python -m uesf_policy_node.training.train --preset tiny --head dual-td --val "$VAL" --out "$out" \
    --steps "$steps" "${from[@]}" "$@" --freeze-vision --aux-heads --grid-pos-embed --lr 3e-4 --weight-decay 0.1 \
    --token-noise 0.3 --token-dropout 0.1 --history-dropout 0.3 --history-dropout-scope in-view \
    --chunk-len 1 --val-every 500 --val-batches 40 --patience 100 --threads "$THREADS" --no-progress
}

stage "1/6 teacher data ($TEACHER) -> $DATA, $VAL"
gen --split val --episodes "$VAL_EPISODES" --out "$VAL"
gen --split train --episodes "$TRAIN_EPISODES" --out "$DATA"

stage "2/6 perception pretraining -> $RUNS/perception"
if finished "$RUNS/perception/last/state.json" "$PERCEPTION_STEPS"; then
  echo "[train_follow] $RUNS/perception: done ($PERCEPTION_STEPS steps)"
else
  resume=(); [ -f "$RUNS/perception/last/state.json" ] && resume=(--resume)
  python -m uesf_policy_node.training.perception --data "$DATA" --val "$VAL" --out "$RUNS/perception" \
    --head dual-td --steps "$PERCEPTION_STEPS" --threads "$THREADS" --no-progress "${resume[@]}"
fi

stage "3/6 feature caches (frozen towers of $RUNS/perception)"
cache "$DATA" "$VAL"

stage "4/6 policy on the teacher's data -> $RUNS/r0"
train "$RUNS/r0" "$POLICY_STEPS" "$RUNS/perception" --memory-bins 8 --data "$DATA"

data=("$DATA"); repeat=(1)
for r in $(seq 1 "$ROUNDS"); do
  stage "5/6 round $r of $ROUNDS: $RUNS/r$((r - 1))/last drives, $TEACHER labels -> $DATA-r$r, $RUNS/r$r"
  gen --split train --episodes "$ROUND_EPISODES" --start $((TRAIN_EPISODES + (r - 1) * ROUND_EPISODES)) \
    --out "$DATA-r$r" --driver "$RUNS/r$((r - 1))/last" --beta 0.0 --round "$r"
  cache "$DATA-r$r"
  data+=("$DATA-r$r"); repeat+=(2)
  train "$RUNS/r$r" "$ROUND_STEPS" "$RUNS/r$((r - 1))/last" --data "${data[@]}" --data-repeat "${repeat[@]}"
done

last="$RUNS/r$ROUNDS/last"
stage "6/6 bench: $last, follow-only, first $BENCH_EPISODES single test episodes"
json="$OUTPUTS/r$ROUNDS-follow-$BENCH_EPISODES.json"
if [ -f "$json" ]; then echo "[train_follow] $json: done"; else
  resume=(); [ -f "$json.partial.jsonl" ] && resume=(--resume)
  python -m uesf_sim_bridge.cli.bench --split test --setting single --mode follow --episodes "$BENCH_EPISODES" \
    --policy "$last" --json "$json" --no-progress "${resume[@]}"
fi
stage "done: $last"
