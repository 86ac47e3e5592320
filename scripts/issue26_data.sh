#!/usr/bin/env bash
# The drives of the issue-26 retraining (docs/results.md, "Retraining in progress (issue 26)").
#   bash scripts/issue26_data.sh [DATA]        (DATA default ../data_issue26: beside the repository,
#                                              never inside it; a relative DATA is taken from the repo root)
# Deterministic: every drive is a function of its seed, so this regenerates the data bit for bit
# on any machine (DIS flow with the same OpenCV build). Finished drives and cached flows are skipped.
#   train: 48 drives, seeds 3000-3047   (training only)
#   val:    4 drives, seeds 4000-4003   (validation during training: checkpoint choice only)
#   test:   8 drives, seeds 5000-5007   (never used for training or tuning; the final scores)
# 60 frames each at 416x128, as the drives of the bundled models (seeds 0-11 train, 1000-1004
# eval, 500-501 stabilize tuning, 2000-2002 cut tests: none of them reused here). The variety
# the generator offers is per seed: 2 or 4 lanes, straight or curved roads, ego speed profiles
# (cruise 7-13 m/s with stops), lead cars and traffic in other lanes, building/tree/pole layouts
# and procedural textures. The lighting (one sun, light haze) is fixed in the generator.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${1:-../data_issue26}
mkdir -p "$DATA"
run() { nice -n 19 "$@"; }
# val and test in the background (other roots: no shared files with train), train meanwhile
(
  run flowgru synth --out "$DATA/synth_val" --drives 4 --frames 60 --seed 4000 --size 416x128
  run flowgru flow --data "$DATA/synth_val" --method dis --workers 1 --no-progress
  run flowgru synth --out "$DATA/synth_test" --drives 8 --frames 60 --seed 5000 --size 416x128
  run flowgru flow --data "$DATA/synth_test" --method dis --workers 1 --no-progress
) > "$DATA/gen_valtest.log" 2>&1 &
other=$!
# train in two halves at once (a root takes one writer: the second half goes to its own root
# and its drives are moved in; every drive depends on its seed only, so the result is the same
# as one call with --drives 48)
have() { [ -f "$DATA/synth_train/2000_01_01/2000_01_01_drive_$1_sync/synth.json" ]; }
if ! have 3047; then
  run flowgru synth --out "$DATA/synth_train_part2" --drives 24 --frames 60 --seed 3024 \
    --size 416x128 > "$DATA/gen_train_part2.log" 2>&1 &
  part2=$!
fi
run flowgru synth --out "$DATA/synth_train" --drives 24 --frames 60 --seed 3000 --size 416x128 \
  > "$DATA/gen_train.log" 2>&1
if [ -n "${part2:-}" ]; then
  wait "$part2"
  for seed in $(seq 3024 3047); do
    d=2000_01_01/2000_01_01_drive_${seed}_sync
    have "$seed" || { rm -rf "${DATA:?}/synth_train/$d"; mv "$DATA/synth_train_part2/$d" "$DATA/synth_train/$d"; }
  done
  rm -rf "${DATA:?}/synth_train_part2"
fi
for seed in $(seq 3000 3047); do have "$seed" || { echo "drive $seed missing" >&2; exit 1; }; done
run flowgru flow --data "$DATA/synth_train" --method dis --workers 1 --no-progress \
  >> "$DATA/gen_train.log" 2>&1
wait "$other"
tail -n 2 "$DATA/gen_train.log" "$DATA/gen_valtest.log"
