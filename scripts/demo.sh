#!/usr/bin/env bash
# The main job on defaults: set up, collect a small expert dataset in two scenarios, describe it, and save a
# Rerun recording of its first episode. Outputs land in runs/demo/ (override with OUT=DIR).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export SVT_LOG=1
OUT=${OUT:-runs/demo}
mkdir -p "$OUT"
.venv/bin/ilkit collect --env roundabout,intersection --episodes 6 --root "$OUT/dataset" --resume
.venv/bin/ilkit info "$OUT/dataset"
.venv/bin/ilkit viz "$OUT/dataset" --episode 0 --save "$OUT/episode0.rrd"
echo
echo "dataset:   $OUT/dataset   (LeRobotDataset('local/dataset', root='$OUT/dataset'))"
echo "recording: $OUT/episode0.rrd   (open with: .venv/bin/rerun $OUT/episode0.rrd)"
