#!/usr/bin/env bash
# Issue 13's experiment: surcomb4, 1M env steps per run, one run at a time on one thread (a core stays free).
# Complete method groups first (seeds 0-1 of every method, then 2-3). Each sweep is resumable: run this again
# after any interruption and it skips finished runs, resumes interrupted ones and starts missing ones.
#   RUNS_DIR (default ~/trama-runs/surcomb4_1M): run folders, checkpoints and buffers (not committed).
#   TRAMA (default: trama): the command, e.g. "python -m trama_cli.cli.app".
#   PARALLEL (default 1): runs at once within each sweep, one thread each.
# Arguments: the grids to run, in order (default: all five below). Two lanes on two cores, e.g.
#   run_experiment.sh trama_released_seeds01 trama_paper_seeds01 trama_released_seeds23 &
#   run_experiment.sh baselines_seeds01 baselines_seeds23 &
# (each sweep holds its own lock, so a grid is never run by two lanes at once). The class-input ablation at
# training time, after those: PARALLEL=2 run_experiment.sh qplex_released_seeds01 qplex_released_seeds23
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
runs="${RUNS_DIR:-$HOME/trama-runs/surcomb4_1M}"
trama=${TRAMA:-trama}
parallel=${PARALLEL:-1}
grids=("$@")
[ ${#grids[@]} -eq 0 ] && grids=(trama_released_seeds01 baselines_seeds01 trama_paper_seeds01 trama_released_seeds23 baselines_seeds23)
for grid in "${grids[@]}"; do
  [ -f "$here/grids/$grid.yaml" ] || { echo "run_experiment.sh: no grid $grid in $here/grids" >&2; exit 2; }
done
for grid in "${grids[@]}"; do
  nice -n 19 $trama sweep "$here/grids/$grid.yaml" --runs-dir "$runs" --parallel "$parallel" --threads-per-run 1
done
