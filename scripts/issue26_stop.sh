#!/usr/bin/env bash
# Stop the issue-26 runs at their next checkpoint (nothing recomputed on resume):
#   bash scripts/issue26_stop.sh [RUNS] [DEADLINE]
# RUNS: default data_issue26/runs beside the repository; PIDs from
# ${PIDS:-/tmp/flowgru_train.pids} (the order of scripts/issue26_train.sh: flowgru, per_frame).
# Each run is killed as soon as its log gets a new checkpoint (at the end of an even epoch:
# after that epoch's validation, which the resume would skip), or at DEADLINE (date -d syntax;
# relative is safest, default '20 minutes'), whichever comes first; a run past its deadline
# loses only the steps since its last checkpoint (the resume recomputes them exactly). Works on runs paused with SIGSTOP (SIGTERM ends a stopped process too).
set -euo pipefail
RUNS=${1:-$(dirname "$0")/../../data_issue26/runs}
DEADLINE=$(date -d "${2:-20 minutes}" +%s)
if [ "$DEADLINE" -le "$(date +%s)" ]; then  # "00:05" before midnight is today's, long past
  echo "deadline $(date -u -d "@$DEADLINE") is not in the future; give e.g. '15 minutes'" >&2
  exit 2
fi
PIDS=${PIDS:-/tmp/flowgru_train.pids}
mapfile -t pids < "$PIDS"
names=(flowgru per_frame)
declare -A seen done_
for i in 0 1; do seen[$i]=$(grep -c . "$RUNS/${names[$i]}/log.jsonl" || true); done
epoch_steps=36
while :; do
  left=0
  for i in 0 1; do
    [ -n "${done_[$i]:-}" ] && continue
    pid=${pids[$i]} log=$RUNS/${names[$i]}/log.jsonl
    if ! kill -0 "$pid" 2> /dev/null; then done_[$i]=1; echo "${names[$i]}: not running"; continue; fi
    new=$(tail -n +"$((seen[$i] + 1))" "$log" | grep -E '"event": "(checkpoint|val)"' | tail -n 1 || true)
    stop=
    if [ -n "$new" ]; then
      step=$(sed -E 's/.*"step": ([0-9]+).*/\1/' <<< "$new")
      if grep -q '"event": "val"' <<< "$new" || [ $((step % (2 * epoch_steps))) -ne 0 ]; then
        stop="after the checkpoint of step $step"
      fi
    fi
    [ -z "$stop" ] && [ "$(date +%s)" -ge "$DEADLINE" ] && stop="at the deadline"
    if [ -n "$stop" ]; then
      kill -TERM "$pid"; done_[$i]=1
      echo "${names[$i]} (pid $pid) stopped $stop, $(date -u +%H:%M:%S)"
    else
      left=1
    fi
  done
  [ "$left" = 0 ] && break
  sleep 2
done
