#!/usr/bin/env bash
# Reproduce docs/results.md: train the small models on synthetic drives, predict on unseen
# drives and on the KITTI snippet, evaluate, and write the tables and the plot.
#   bash scripts/reproduce.sh [SHARED]
# SHARED: the test-data folder holding data/kitti_raw_snippet (a KITTI raw excerpt that cannot
# ship with the repository: what it is and how to make one from the KITTI download is in
# docs/data.md, "Test data"); default $FLOWGRU_SHARED, else the folder `shared` beside the repo.
# Steps that are already done (drives, flows, finished runs, predictions) are skipped.
set -euo pipefail
cd "$(dirname "$0")/.."
SHARED=${1:-${FLOWGRU_SHARED:-../shared}}
KITTI="$SHARED/data/kitti_raw_snippet"
MODELS=${MODELS:-"flowgru per_frame convgru flowgru_noconf"}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}

# 1. data: 12 training drives (seeds 0-11), 5 evaluation drives (seeds 1000-1004)
flowgru synth --out data/synth_train --drives 12 --frames 60 --seed 0 --size 416x128
flowgru synth --out data/synth_eval --drives 5 --frames 60 --seed 1000 --size 416x128
flowgru flow --data data/synth_train --method dis --workers 2

# 2. training (one thread each; two at a time fit the 2 cores)
overrides() {
  case "$1" in
    flowgru) echo "--set model.memory=flowgru" ;;
    per_frame) echo "--set model.memory=none" ;;
    convgru) echo "--set model.memory=convgru" ;;
    flowgru_noconf) echo "--set model.memory=flowgru --set model.confidence=false" ;;
  esac
}
for name in $MODELS; do
  if [ ! -f "runs/$name/model.safetensors" ]; then
    # shellcheck disable=SC2046
    flowgru train --config synthetic_cpu_small --out "runs/$name" --resume \
      $(overrides "$name") --set train.progress=false > "runs/$name.log" 2>&1
  fi
done

# 3. predictions (DIS flow, as in training) and 4. evaluation
mkdir -p results
for name in $MODELS; do
  ckpt="runs/$name/model.safetensors"
  flowgru predict data/synth_eval --out "preds/synth/$name" --checkpoint "$ckpt" --no-video --quiet
  for flow in gt farneback; do
    flowgru evaluate --pred "preds/synth/$name" --data data/synth_eval --crop none \
      --tdt-flow "$flow" --label "$name" --out "results/synth_${name}_${flow}.json" \
      --per-frame "results/synth_${name}_${flow}.csv" --quiet
  done
  if [ -d "$KITTI" ]; then
    flowgru predict "$KITTI" --out "preds/kitti/$name" --checkpoint "$ckpt" --size 416x128 \
      --no-video --quiet
    flowgru evaluate --pred "preds/kitti/$name" --data "$KITTI" --crop garg \
      --tdt-flow farneback --label "$name" --out "results/kitti_${name}_farneback.json" \
      --per-frame "results/kitti_${name}_farneback.csv" --quiet
  fi
done
# the true depth as a reference row: its TDT is the scene's own motion along the trajectories
python - <<'PY'
import shutil
from pathlib import Path
for gt in Path("data/synth_eval").glob("*/*_sync/proj_depth/groundtruth/image_02/*.png"):
    drive = gt.parents[3]
    target = Path("preds/synth/ground_truth") / drive.parent.name / drive.name / "image_02"
    target.mkdir(parents=True, exist_ok=True)
    shutil.copy(gt, target / gt.name)
PY
for flow in gt farneback; do
  flowgru evaluate --pred preds/synth/ground_truth --data data/synth_eval --crop none \
    --tdt-flow "$flow" --label ground_truth --out "results/synth_ground_truth_${flow}.json" \
    --per-frame "results/synth_ground_truth_${flow}.csv" --quiet
done
python scripts/results_tables.py results --plot docs/tdt_over_time.png > results/tables.md
cat results/tables.md
