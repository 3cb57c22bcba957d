#!/usr/bin/env bash
# The paper's three heads (single, dual-pa, dual-td) trained by the same pipeline on the same data
# and compared on the same test episodes (docs/training.md, "Comparing the heads"):
#   1. single and dual-pa: scripts/train_seekfollow.sh's stage 3 with another head, from the same
#      follow-only student (runs/follow/r1, converted with train --convert-head), on the same
#      seek-and-follow and follow-only data, the same steps and flags; dual-td is that stage's
#      own run ($RUNS/s0)
#   2. the three on the first $BENCH_EPISODES test episodes of each setting (eval_heads.py, traced),
#      with the privileged expert, the data teacher ($TEACHER) and random on the same episodes
#   3. the closed-loop routing figure of the two dual heads (routing_closed_loop.py)
# Needs scripts/train_seekfollow.sh's data, caches and $RUNS/s0 (run it first).  Every stage
# resumes after an interruption (run the same command again); a finished stage is skipped.
#   bash scripts/compare_heads.sh
PIPELINE=compare_heads
# shellcheck source=lib/pipeline.sh
source "$(dirname "${BASH_SOURCE[0]}")/lib/pipeline.sh"

INIT=${INIT:-runs/follow/r1/last}
DATA=${DATA:-data/sf}
FOLLOW_DATA=${FOLLOW_DATA:-data/follow}
VAL=${VAL:-data/sf-val}
RUNS=${RUNS:-runs/sf}                  # $RUNS/s0 is the dual-td; the others go to $RUNS/heads
OUTPUTS=${OUTPUTS:-outputs/heads-sf}
TEACHER=${TEACHER:-teacher-servo-b}   # train_seekfollow.sh's data teacher
THREADS=${THREADS:-2}
POLICY_STEPS=${POLICY_STEPS:-3000}     # as train_seekfollow.sh's stage 3
BENCH_EPISODES=${BENCH_EPISODES:-50}   # per setting
FIGURE=${FIGURE:-docs/figures/routing-closed-loop.png}

for need in "$INIT/model.safetensors" "$RUNS/s0/last/model.safetensors" "$DATA" "$VAL" "$FOLLOW_DATA"; do
  [ -e "$need" ] || { echo "[$PIPELINE] $need is not there: run scripts/train_seekfollow.sh first" >&2; exit 2; }
done

for head in single dual-pa; do
  stage "1/3 $head from $INIT (converted) on $DATA and $FOLLOW_DATA -> $RUNS/heads/$head-s0"
  HEAD=$head train_policy "$RUNS/heads/$head-s0" "$POLICY_STEPS" "$INIT" --convert-head \
    --data "$DATA" "$FOLLOW_DATA" --data-repeat 1 1 --val "$VAL" --threads "$THREADS"
done

stage "2/3 bench: the three heads, first $BENCH_EPISODES test episodes of each setting -> $OUTPUTS"
python benchmarks/eval_heads.py --policy "single=$RUNS/heads/single-s0/last" \
  --policy "dual-pa=$RUNS/heads/dual-pa-s0/last" --policy "dual-td=$RUNS/s0/last" \
  --policy expert=expert --policy "$TEACHER=$TEACHER" --policy random=random \
  --episodes "$BENCH_EPISODES" --jobs 2 --trace --out "$OUTPUTS" | tee "$OUTPUTS/table.md"

stage "3/3 the routing of the dual heads in their own rollouts -> $FIGURE"
python benchmarks/routing_closed_loop.py "$OUTPUTS/traces/dual-td-single" "$OUTPUTS/traces/dual-pa-single" \
  "$OUTPUTS/traces/dual-td-multi" "$OUTPUTS/traces/dual-pa-multi" --png "$FIGURE" | tee "$OUTPUTS/routing.md"
stage "done: $OUTPUTS/table.md, $OUTPUTS/routing.md, $FIGURE"
