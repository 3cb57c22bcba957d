#!/usr/bin/env bash
# One command from nothing to the shipped default (docs/training.md, "The shipped default"):
#   1. the follow-only and seek-and-follow pipelines as they are (their towers learn the
#      follow-only teacher data's 300 people), two rounds each, for their labelled frames
#   2. perception on every labelled train frame those made (1,080 episodes, 1,746 people)
#   3. both pipelines again on hard-linked copies of their data (the originals keep their feature
#      caches) with those towers frozen: the follow-only student and one round, then the
#      seek-and-follow student and one round, and its benchmark rows
# The default is $RUNS_SF/s1/last.  Every stage resumes after an interruption and a finished stage
# is skipped: run the same command again.  Its stages were run here separately, not yet as this one
# command: about 3 h 20 min for step 1, 20 min for step 2, 1 h 30 min for step 3 (docs/training.md).
#   bash scripts/train_shipped.sh 2>&1 | tee -a outputs/train_shipped.log
PIPELINE=train_shipped
# shellcheck source=lib/pipeline.sh
source "$(dirname "${BASH_SOURCE[0]}")/lib/pipeline.sh"

THREADS=${THREADS:-2}
PERCEPTION_STEPS=${PERCEPTION_STEPS:-2500}
P2=${P2:-data/p2}                  # the hard-linked copies the new towers' caches go to
RUNS_FOLLOW=${RUNS_FOLLOW:-runs/perc2}
RUNS_SF=${RUNS_SF:-runs/perc2-sf}

stage "1/3 the two pipelines on their own towers (runs/follow, runs/sf; two rounds each)"
bash scripts/train_follow.sh
ROUNDS=2 bash scripts/train_seekfollow.sh

stage "2/3 perception on every labelled train frame -> $RUNS_FOLLOW/perception"
train_perception "$RUNS_FOLLOW/perception" "$PERCEPTION_STEPS" --val data/sf-val --threads "$THREADS" \
  --data data/follow data/follow-r1 data/follow-r2 data/sf data/sf-r1 data/sf-r2

stage "3/3 both pipelines on those towers, on hard-linked copies in $P2"
mkdir -p "$P2"
for d in follow follow-val sf sf-val; do
  if [ ! -d "$P2/$d" ]; then   # a copy killed half-way is made again (cp into an existing dir would nest)
    rm -rf "$P2/$d.tmp" && cp -al "data/$d" "$P2/$d.tmp" && mv "$P2/$d.tmp" "$P2/$d"
  fi
done
DATA=$P2/follow VAL=$P2/follow-val RUNS=$RUNS_FOLLOW OUTPUTS=outputs/perc2 ROUNDS=1 \
  bash scripts/train_follow.sh
FOLLOW_RUNS=$RUNS_FOLLOW FOLLOW_DATA=$P2/follow DATA=$P2/sf VAL=$P2/sf-val RUNS=$RUNS_SF \
  OUTPUTS=outputs/perc2-sf bash scripts/train_seekfollow.sh
stage "done: the default candidate is $RUNS_SF/s1/last"
