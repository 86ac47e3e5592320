#!/usr/bin/env bash
# Start or resume both issue-26 runs (docs/results.md, "Retraining in progress (issue 26)"):
# FlowGRU and the per-frame model (memory: none), identical otherwise, config synthetic_cpu_long.
#   bash scripts/issue26_train.sh [DATA] [RUNS]
# DATA: the drives of scripts/issue26_data.sh (default ../data_issue26, beside the repository;
#       a relative DATA is taken from the repository root);
# RUNS: the run folders (default DATA/runs): RUNS/flowgru, RUNS/per_frame, logs RUNS/NAME.log.
# Each run: one torch thread, nice 19, in the background; their PIDs go one per line to
# ${PIDS:-/tmp/flowgru_train.pids}. A folder with checkpoints is resumed exactly from the
# latest (the trainer saves every 12 steps and at the end of every 36-step epoch); an empty
# one starts fresh.
# On a fresh machine a run folder without checkpoints is seeded from the repo's
# checkpoints/issue26/NAME/ (the latest committed checkpoint and the log so far), so the
# same command continues the committed runs.
# Stop a run with kill PID (best right after a "checkpoint" line in RUNS/NAME/log.jsonl;
# the steps since the last checkpoint are recomputed, bit for bit, on resume).
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=$(realpath "${1:-../data_issue26}")
RUNS=$(realpath -m "${2:-$DATA/runs}")
PIDS=${PIDS:-/tmp/flowgru_train.pids}
for d in synth_train synth_val; do
  [ -d "$DATA/$d" ] || { echo "no $DATA/$d: run scripts/issue26_data.sh $DATA first" >&2; exit 1; }
done
mkdir -p "$RUNS"
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
: > "$PIDS"
for name in flowgru per_frame; do
  case $name in flowgru) memory=flowgru ;; per_frame) memory=none ;; esac
  committed=checkpoints/issue26/$name
  if ! ls "$RUNS/$name/checkpoints"/ckpt_*.pt > /dev/null 2>&1 \
    && ls "$committed"/ckpt_*.pt > /dev/null 2>&1; then
    mkdir -p "$RUNS/$name/checkpoints"
    cp "$committed"/ckpt_*.pt "$RUNS/$name/checkpoints/"
    [ -f "$RUNS/$name/log.jsonl" ] || cp "$committed/log.jsonl" "$RUNS/$name/log.jsonl"
    echo "$name: seeded from $committed"
  fi
  nohup nice -n 19 flowgru train --config synthetic_cpu_long --out "$RUNS/$name" --resume \
    --set "model.memory=$memory" --set "data.root=$DATA/synth_train" \
    --set "val.root=$DATA/synth_val" >> "$RUNS/$name.log" 2>&1 &
  echo $! >> "$PIDS"
  echo "$name: pid $! log $RUNS/$name.log run $RUNS/$name"
done
