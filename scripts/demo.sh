#!/usr/bin/env bash
# The main job on defaults: set up; collect a small expert dataset (roundabout + intersection); describe it;
# save a Rerun recording of episode 0; train BC for a few minutes on CPU; evaluate it in closed loop on
# unseen roundabout seeds beside the expert. Everything lands in runs/demo/ (override with OUT=DIR).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export SVT_LOG=1
OUT=${OUT:-runs/demo}
ILKIT=.venv/bin/ilkit
mkdir -p "$OUT"
$ILKIT collect --env roundabout,intersection --episodes 20 --root "$OUT/dataset" --resume
$ILKIT info "$OUT/dataset"
$ILKIT viz "$OUT/dataset" --episode 0 --save "$OUT/episode0.rrd"
resume=(); [ -d "$OUT/train-bc" ] && resume=(--resume)
$ILKIT train --policy bc --dataset "$OUT/dataset" --steps 2000 --output "$OUT/train-bc" "${resume[@]}"
rm -rf "$OUT/eval"
$ILKIT eval --policy-path "bc=$OUT/train-bc" --env roundabout --episodes 5 --seed 10000 --expert-row \
  --output "$OUT/eval"
echo
echo "dataset:    $OUT/dataset     (LeRobotDataset('local/dataset', root='$OUT/dataset'))"
echo "recording:  $OUT/episode0.rrd  (open with: .venv/bin/rerun $OUT/episode0.rrd)"
echo "checkpoint: $OUT/train-bc/checkpoints/last/pretrained_model"
echo "evaluation: $OUT/eval/results.md, metrics.json, *.png, rollouts.rrd"
