#!/usr/bin/env bash
# One command from nothing to a seek-and-follow student (docs/training.md, "The seek-and-follow
# pipeline"): the follow-only student of scripts/train_follow.sh learns to seek as well.
#   0. the follow-only pipeline, if its runs are not there (its perception towers and round-1 student)
#   1. seek-and-follow teacher data (teacher-servo-b: it tours the rooms, the one the instruction
#      names first, until the camera has shown the target, then servo-follows), single and multi
#   2. feature caches of every frame with the follow pipeline's frozen towers
#   3. the policy from the follow student's weights on the seek-and-follow data and the
#      follow-only data (so following is not forgotten)
#   4. on-policy rounds: the last student drives new train episodes of both settings, the teacher
#      labels them, training resumes from the last weights
#   5. the benchmark's seek-and-follow rows of the last student, single and multi
# Every stage resumes after an interruption (run the same command again); a finished stage is
# skipped.  Scale with the environment variables below.
#   bash scripts/train_seekfollow.sh      # log: tee it; run it again after an interruption
PIPELINE=train_seekfollow
# shellcheck source=lib/pipeline.sh
source "$(dirname "${BASH_SOURCE[0]}")/lib/pipeline.sh"

FOLLOW_RUNS=${FOLLOW_RUNS:-runs/follow}   # scripts/train_follow.sh's runs: perception, r1
FOLLOW_DATA=${FOLLOW_DATA:-data/follow}   # and its teacher data
INIT=${INIT:-$FOLLOW_RUNS/r1/last}
DATA=${DATA:-data/sf}              # seek-and-follow teacher episodes; round r goes to $DATA-r$r
VAL=${VAL:-data/sf-val}
RUNS=${RUNS:-runs/sf}              # s0 (teacher data), s1.. (after each round)
OUTPUTS=${OUTPUTS:-outputs/sf}
TEACHER=${TEACHER:-teacher-servo-b}
WORKERS=${WORKERS:-2}
THREADS=${THREADS:-2}              # training threads: run nothing CPU-bound beside it on 2 cores
TRAIN_SINGLE=${TRAIN_SINGLE:-200}  # seek-and-follow train episodes per setting
TRAIN_MULTI=${TRAIN_MULTI:-100}
VAL_EPISODES=${VAL_EPISODES:-12}   # per setting
ROUNDS=${ROUNDS:-1}
ROUND_EPISODES=${ROUND_EPISODES:-60}   # per setting and round
POLICY_STEPS=${POLICY_STEPS:-3000}
ROUND_STEPS=${ROUND_STEPS:-1500}
BENCH_EPISODES=${BENCH_EPISODES:-100}  # per setting

if [ ! -f "$INIT/model.safetensors" ] || [ ! -f "$FOLLOW_RUNS/perception/config.json" ]; then
  stage "0/5 the follow-only pipeline ($INIT is not there)"
  DATA=$FOLLOW_DATA RUNS=$FOLLOW_RUNS bash scripts/train_follow.sh
fi

gen() {
  python -m uesf_sim_bridge.cli.gen_data --teacher "$TEACHER" --mode seek-follow --workers "$WORKERS" \
    --no-progress "$@"
}
cache() { python -m uesf_policy_node.training.feature_cache --checkpoint "$FOLLOW_RUNS/perception" --data "$@" \
  --threads "$THREADS" --no-progress; }

stage "1/5 teacher data ($TEACHER, seek-and-follow) -> $DATA, $VAL"
gen --split val --setting single --episodes "$VAL_EPISODES" --out "$VAL"
gen --split val --setting multi --episodes "$VAL_EPISODES" --out "$VAL"
gen --split train --setting single --episodes "$TRAIN_SINGLE" --out "$DATA"
gen --split train --setting multi --episodes "$TRAIN_MULTI" --out "$DATA"

mkdir -p "$OUTPUTS"
stage "2/5 feature caches (frozen towers of $FOLLOW_RUNS/perception)"
cache "$DATA" "$VAL" "$FOLLOW_DATA"

stage "3/5 policy from $INIT on $DATA and $FOLLOW_DATA -> $RUNS/s0"
train_policy "$RUNS/s0" "$POLICY_STEPS" "$INIT" --data "$DATA" "$FOLLOW_DATA" --data-repeat 1 1 --val "$VAL" \
  --threads "$THREADS"

data=("$DATA" "$FOLLOW_DATA"); repeat=(1 1)
for r in $(seq 1 "$ROUNDS"); do
  stage "4/5 round $r of $ROUNDS: $RUNS/s$((r - 1))/last drives, $TEACHER labels -> $DATA-r$r, $RUNS/s$r"
  gen --split train --setting single --episodes "$ROUND_EPISODES" --start $((TRAIN_SINGLE + (r - 1) * ROUND_EPISODES)) \
    --out "$DATA-r$r" --driver "$RUNS/s$((r - 1))/last" --beta 0.0 --round "$r"
  gen --split train --setting multi --episodes "$ROUND_EPISODES" --start $((TRAIN_MULTI + (r - 1) * ROUND_EPISODES)) \
    --out "$DATA-r$r" --driver "$RUNS/s$((r - 1))/last" --beta 0.0 --round "$r"
  round_train "$RUNS/s$((r - 1))" "$RUNS/s$r" "$DATA-r$r"
done

last="$RUNS/s$ROUNDS/last"
stage "5/5 bench: $last, seek-and-follow, first $BENCH_EPISODES test episodes of each setting (both at once)"
pids=()
for setting in single multi; do       # bench is one process on one thread: one per core
  bench_row "$OUTPUTS/s$ROUNDS-$setting-$BENCH_EPISODES.json" --setting "$setting" --episodes "$BENCH_EPISODES" \
    --policy "$last" >> "$OUTPUTS/s$ROUNDS-$setting-$BENCH_EPISODES.log" 2>&1 &
  pids+=($!)
done
rc=0; for pid in "${pids[@]}"; do wait "$pid" || rc=$?; done
tail -n 3 "$OUTPUTS/s$ROUNDS-single-$BENCH_EPISODES.log" "$OUTPUTS/s$ROUNDS-multi-$BENCH_EPISODES.log"
[ "$rc" -eq 0 ] || { echo "[$PIPELINE] a bench failed (exit $rc): its log is above" >&2; exit "$rc"; }
stage "done: $last"
