#!/usr/bin/env bash
# One command from nothing to a trained tiny dual-td (docs/training.md, "The learnable pipeline"):
#   1. teacher data with simulator labels (gen_data; resumable, episodes already made are skipped)
#   2. perception pretraining of the towers on single frames (--resume continues)
#   3. feature caches of every frame with the frozen towers (episodes already cached are skipped)
#   4. the policy (projector, backbone, heads) on the cached tokens (--resume continues)
# Every stage resumes after an interruption: run the same command again.  Scale with the
# environment variables below (defaults: the sizes and settings of run B in docs/results.md, whose
# stages ran one by one on 2026-12-15, not yet as this one command; one thread per process: on a
# loaded 2-core machine two OpenMP threads made perception 6x slower).
#   bash scripts/train_default.sh            # then: bench --policy runs/default-dual-td
PIPELINE=train_default
# shellcheck source=lib/pipeline.sh
source "$(dirname "${BASH_SOURCE[0]}")/lib/pipeline.sh"

DATA=${DATA:-data/train}           # training episodes
VAL=${VAL:-data/val}               # validation episodes (val split: unseen scenes)
RUNS=${RUNS:-runs}
HEAD=${HEAD:-dual-td}
WORKERS=${WORKERS:-2}
TRAIN_SINGLE=${TRAIN_SINGLE:-60}   # seek-and-follow episodes per setting, and follow-only ones
TRAIN_MULTI=${TRAIN_MULTI:-40}
TRAIN_FOLLOW=${TRAIN_FOLLOW:-24}
TRAIN_FOLLOW_MULTI=${TRAIN_FOLLOW_MULTI:-13}
VAL_EPISODES=${VAL_EPISODES:-8}
PERCEPTION_STEPS=${PERCEPTION_STEPS:-1100}
POLICY_STEPS=${POLICY_STEPS:-2500}
NICE="nice -n 10"

gen() { $NICE python -m uesf_sim_bridge.cli.gen_data --workers "$WORKERS" --no-progress "$@"; }
stage "1/4 teacher data -> $DATA, $VAL"
gen --split val --setting single --episodes "$VAL_EPISODES" --out "$VAL"
gen --split val --setting multi --episodes "$VAL_EPISODES" --out "$VAL"
gen --split val --setting single --episodes 6 --out "$VAL" --mode follow
gen --split train --setting single --episodes "$TRAIN_SINGLE" --out "$DATA"
[ "$TRAIN_MULTI" -gt 0 ] && gen --split train --setting multi --episodes "$TRAIN_MULTI" --out "$DATA"
[ "$TRAIN_FOLLOW" -gt 0 ] && gen --split train --setting single --episodes "$TRAIN_FOLLOW" --out "$DATA" --mode follow
[ "$TRAIN_FOLLOW_MULTI" -gt 0 ] && gen --split train --setting multi --episodes "$TRAIN_FOLLOW_MULTI" --out "$DATA" --mode follow

stage "2/4 perception pretraining -> $RUNS/perception"
resume=(); [ -f "$RUNS/perception/last/state.json" ] && resume=(--resume)
$NICE python -m uesf_policy_node.training.perception --data "$DATA" --val "$VAL" --out "$RUNS/perception" \
  --head "$HEAD" --steps "$PERCEPTION_STEPS" --threads 1 --no-progress "${resume[@]}"

stage "3/4 feature caches (frozen towers)"
$NICE python -m uesf_policy_node.training.feature_cache --checkpoint "$RUNS/perception" --data "$DATA" "$VAL" \
  --threads 1 --no-progress

stage "4/4 policy on cached tokens -> $RUNS/default-$HEAD"
resume=(); [ -f "$RUNS/default-$HEAD/last/trainer_state.json" ] && resume=(--resume)
init=(--init "$RUNS/perception"); [ ${#resume[@]} -gt 0 ] && init=()
$NICE python -m uesf_policy_node.training.train --preset tiny --head "$HEAD" --data "$DATA" --val "$VAL" \
  --out "$RUNS/default-$HEAD" "${init[@]}" "${resume[@]}" --freeze-vision --aux-heads --grid-pos-embed \
  --steps "$POLICY_STEPS" --lr 3e-4 --weight-decay 0.1 --token-noise 0.5 --token-dropout 0.2 --chunk-len 1 \
  --val-every 250 --val-batches 40 --patience 6 --threads 1 --no-progress
stage "done: $RUNS/default-$HEAD"
