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
PIPELINE=train_follow
# shellcheck source=lib/pipeline.sh
source "$(dirname "${BASH_SOURCE[0]}")/lib/pipeline.sh"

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
gen() {
  python -m uesf_sim_bridge.cli.gen_data --teacher "$TEACHER" --mode follow --setting single \
    --workers "$WORKERS" --no-progress "$@"
}
cache() { python -m uesf_policy_node.training.feature_cache --checkpoint "$RUNS/perception" --data "$@" \
  --threads "$THREADS" --no-progress; }
stage "1/6 teacher data ($TEACHER) -> $DATA, $VAL"
gen --split val --episodes "$VAL_EPISODES" --out "$VAL"
gen --split train --episodes "$TRAIN_EPISODES" --out "$DATA"

stage "2/6 perception pretraining -> $RUNS/perception"
train_perception "$RUNS/perception" "$PERCEPTION_STEPS" --data "$DATA" --val "$VAL" --threads "$THREADS"

stage "3/6 feature caches (frozen towers of $RUNS/perception)"
cache "$DATA" "$VAL"

stage "4/6 policy on the teacher's data -> $RUNS/r0"
train_policy "$RUNS/r0" "$POLICY_STEPS" "$RUNS/perception" --memory-bins 8 --data "$DATA" --val "$VAL" \
  --threads "$THREADS"

data=("$DATA"); repeat=(1)
for r in $(seq 1 "$ROUNDS"); do
  stage "5/6 round $r of $ROUNDS: $RUNS/r$((r - 1))/last drives, $TEACHER labels -> $DATA-r$r, $RUNS/r$r"
  gen --split train --episodes "$ROUND_EPISODES" --start $((TRAIN_EPISODES + (r - 1) * ROUND_EPISODES)) \
    --out "$DATA-r$r" --driver "$RUNS/r$((r - 1))/last" --beta 0.0 --round "$r"
  round_train "$RUNS/r$((r - 1))" "$RUNS/r$r" "$DATA-r$r"
done

last="$RUNS/r$ROUNDS/last"
stage "6/6 bench: $last, follow-only, first $BENCH_EPISODES single test episodes"
bench_row "$OUTPUTS/r$ROUNDS-follow-$BENCH_EPISODES.json" --setting single --mode follow \
  --episodes "$BENCH_EPISODES" --policy "$last"
stage "done: $last"
