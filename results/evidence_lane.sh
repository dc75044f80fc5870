#!/usr/bin/env bash
# Issue 25's runs, one lane: one run at a time on one torch thread, niced, so a core stays free. Training runs
# from a clone frozen at one commit (each run's run.json names it), whatever main does meanwhile:
#   git clone -q /work/main ~/trama-exp && git -C ~/trama-exp checkout -q --detach 552ec3d
#   python3 -m venv ~/trama-exp/.venv && ~/trama-exp/.venv/bin/pip install -q -c ~/trama-exp/constraints.txt -e ~/trama-exp
#   nohup results/evidence_lane.sh > ~/trama-runs/lane.log 2>&1 &
# The grids are read from this script's folder (data, not code). The decisive comparison first: TRAMA `released`
# to 1M and the constant-class arm at 1M, seeds 0-1 then 2-3; then TRAMA `released` (the same run folders,
# extended) and QPLEX to 3M, seeds 0-1 then 2-3. Every 200k checkpoint is kept, so the 1M models stay evaluable. Every sweep is resumable: run the script again after any stop and it skips
# finished runs and resumes the others from their latest checkpoint.
#   RUNS_1M (default ~/trama-runs/surcomb4_1M), RUNS_3M (default ~/trama-runs/surcomb4_3M): run folders.
#   TRAMA (default ~/trama-exp/.venv/bin/trama, the frozen clone's).
#   PARALLEL (default 1): runs of a grid at once. 2 gives this lane both cores (each run still one thread);
#   baselines_lane.sh then waits for this one, which ends issue 25's runs sooner at no cost to issue 24's.
#   A grid whose every run has its model committed in results/ (the third and fourth fields of its queue entry)
#   is skipped, so a machine that lost ~/trama-runs does not retrain what results/ already holds: a sweep skips
#   only the runs whose folders it finds. RESULTS (default: this script's folder) is where those models are read.
#   FROM (default: the first): the grid's file name to start the queue at.
set -euo pipefail
parallel="${PARALLEL:-1}"
case "$parallel" in 1|2) ;; *) echo "$(basename "$0"): PARALLEL must be 1 or 2, got $parallel" >&2; exit 2;; esac
here="$(cd "$(dirname "$0")" && pwd)"
runs_1m="${RUNS_1M:-$HOME/trama-runs/surcomb4_1M}"
runs_3m="${RUNS_3M:-$HOME/trama-runs/surcomb4_3M}"
trama=${TRAMA:-$HOME/trama-exp/.venv/bin/trama}
[ -x "$trama" ] || { echo "evidence_lane.sh: no trama at $trama (set TRAMA or make the frozen clone)" >&2; exit 2; }
results="${RESULTS:-$here}"
r1="$results/surcomb4_3000000/runs_1M/surcomb4"
r3="$results/surcomb4_3000000/runs_3M/surcomb4"
# grid, run folders, where its committed models lie, and its runs' names there
queue=(
  "$here/surcomb4_3000000/grids/trama_released_seeds01_1M.yaml $runs_3m $r1 trama/trama-released_seed0,trama/trama-released_seed1"
  "$here/surcomb4_1000000/grids/constant_class_seed1.yaml $runs_1m $r1 trama/trama-released+constant-class_seed1"
  "$here/surcomb4_3000000/grids/trama_released_seeds23_1M.yaml $runs_3m $r1 trama/trama-released_seed2,trama/trama-released_seed3"
  "$here/surcomb4_1000000/grids/constant_class_seeds23.yaml $runs_1m $r1 trama/trama-released+constant-class_seed2,trama/trama-released+constant-class_seed3"
  "$here/surcomb4_3000000/grids/trama_released_seeds01.yaml $runs_3m $r3 trama/trama-released_seed0,trama/trama-released_seed1"
  "$here/surcomb4_3000000/grids/qplex_seeds01.yaml $runs_3m $r3 qplex/qplex_seed0,qplex/qplex_seed1"
  "$here/surcomb4_3000000/grids/trama_released_seeds23.yaml $runs_3m $r3 trama/trama-released_seed2,trama/trama-released_seed3"
  "$here/surcomb4_3000000/grids/qplex_seeds23.yaml $runs_3m $r3 qplex/qplex_seed2,qplex/qplex_seed3"
)
committed() {  # every run named in $2 (comma-separated) has its model under $1
  local name
  for name in ${2//,/ }; do [ -f "$1/$name/model.pt" ] || return 1; done
}
for item in "${queue[@]}"; do
  read -r grid runs <<<"$item"
  [ -f "$grid" ] || { echo "evidence_lane.sh: no grid $grid" >&2; exit 2; }
done
if [ -n "${FROM:-}" ]; then
  for i in "${!queue[@]}"; do
    read -r grid runs <<<"${queue[$i]}"
    if [ "$(basename "$grid")" = "$FROM" ]; then queue=("${queue[@]:$i}"); break; fi
    [ "$i" = $((${#queue[@]} - 1)) ] && { echo "evidence_lane.sh: FROM=$FROM names no grid of the queue" >&2; exit 2; }
  done
fi
cd "$HOME"  # nothing to import from here (the sweep also starts its runs with python -P)
echo "$(date -u +%FT%TZ) lane: training with $trama ($(git -C "$(dirname "$trama")/../.." rev-parse --short HEAD 2>/dev/null || echo '?'))"
for item in "${queue[@]}"; do
  read -r grid runs done_dir names <<<"$item"
  if committed "$done_dir" "$names"; then echo "$(date -u +%FT%TZ) lane: $(basename "$grid"): committed in $done_dir, skipped"; continue; fi
  echo "$(date -u +%FT%TZ) lane: $grid -> $runs"
  nice -n 19 "$trama" sweep "$grid" --runs-dir "$runs" --parallel "$parallel" --threads-per-run 1
done
echo "$(date -u +%FT%TZ) lane: all done"
