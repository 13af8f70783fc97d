#!/usr/bin/env bash
# Reproduces docs/RESULTS.md's baseline table: collect 60 expert episodes (roundabout + intersection, seeds
# 0-59, no images), train bc and bc_perturb, and evaluate both beside the expert on 20 unseen seeds
# (10000-10019) of each scenario. Outputs in runs/baselines/ (override with OUT=DIR).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export SVT_LOG=1
OUT=${OUT:-runs/baselines}
STEPS=${STEPS:-3000}
ILKIT=.venv/bin/ilkit
$ILKIT collect --env roundabout,intersection --episodes 60 --no-images --root "$OUT/dataset" --resume
for p in bc bc_perturb; do
  [ -d "$OUT/train-$p" ] || $ILKIT train --policy "$p" --dataset "$OUT/dataset" --steps "$STEPS" --output "$OUT/train-$p"
done
for env in roundabout intersection; do
  rm -rf "$OUT/eval-$env"
  $ILKIT eval --policy-path "bc=$OUT/train-bc" "bc_perturb=$OUT/train-bc_perturb" --env "$env" \
    --episodes 20 --seed 10000 --expert-row --output "$OUT/eval-$env"
done
cat "$OUT"/eval-*/results.md
