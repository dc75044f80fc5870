#!/usr/bin/env bash
# Issue 25's runs, one lane: one run at a time on one torch thread, niced, so a core stays free.
# Run it from a git worktree frozen at one commit (each run's run.json names it), e.g.
#   git -C /work/main worktree add --detach ~/trama-exp <commit>
#   python3 -m venv ~/trama-exp/.venv && ~/trama-exp/.venv/bin/pip install -c ~/trama-exp/constraints.txt -e ~/trama-exp
#   nohup ~/trama-exp/results/evidence_lane.sh > ~/trama-runs/lane.log 2>&1 &
# Complete groups first: seeds 0-1 of every arm, then seeds 2-3. Every sweep is resumable: run the script again
# after any stop and it skips finished runs and resumes the others from their latest checkpoint.
#   RUNS_1M (default ~/trama-runs/surcomb4_1M), RUNS_3M (default ~/trama-runs/surcomb4_3M): run folders.
#   TRAMA (default: the trama beside this script's venv, else `trama`).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
runs_1m="${RUNS_1M:-$HOME/trama-runs/surcomb4_1M}"
runs_3m="${RUNS_3M:-$HOME/trama-runs/surcomb4_3M}"
default_trama="$here/../.venv/bin/trama"
[ -x "$default_trama" ] || default_trama=trama
trama=${TRAMA:-$default_trama}
queue=(
  "$here/surcomb4_1000000/grids/constant_class_seeds01.yaml $runs_1m"
  "$here/surcomb4_3000000/grids/trama_released_seeds01.yaml $runs_3m"
  "$here/surcomb4_3000000/grids/qplex_seeds01.yaml $runs_3m"
  "$here/surcomb4_1000000/grids/constant_class_seeds23.yaml $runs_1m"
  "$here/surcomb4_3000000/grids/trama_released_seeds23.yaml $runs_3m"
  "$here/surcomb4_3000000/grids/qplex_seeds23.yaml $runs_3m"
)
for item in "${queue[@]}"; do
  read -r grid runs <<<"$item"
  echo "$(date -u +%FT%TZ) lane: $grid -> $runs"
  nice -n 19 "$trama" sweep "$grid" --runs-dir "$runs" --parallel 1 --threads-per-run 1
done
echo "$(date -u +%FT%TZ) lane: all done"
