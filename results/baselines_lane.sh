#!/usr/bin/env bash
# Issue 24's runs, one lane after issue 25's: the five later baselines on surcomb4 to 1M, 2 seeds each, one run at
# a time on one torch thread, niced, from a clone frozen at one commit (each run's run.json names it; MASER seed 0
# trained at ed42a44, every later run at f588f5d, results/surcomb4_1000000/README.md says why):
#   git clone -q /work/main ~/trama-exp-baselines && git -C ~/trama-exp-baselines checkout -q --detach f588f5d
#   python3 -m venv ~/trama-exp-baselines/.venv
#   ~/trama-exp-baselines/.venv/bin/pip install -q -c ~/trama-exp-baselines/constraints.txt -e ~/trama-exp-baselines
#   setsid nohup results/baselines_lane.sh >> ~/trama-runs/baselines_lane.log 2>&1 < /dev/null &
# It waits while evidence_lane.sh runs (the two would share one core), then runs its grids; every sweep resumes
# from the latest checkpoints and skips finished runs, so rerunning it after any stop is safe.
#   RUNS (default ~/trama-runs/surcomb4_1M_baselines), TRAMA (default ~/trama-exp-baselines/.venv/bin/trama).
#   RESULTS (default: this script's folder): where committed models are looked for.
#   ALONGSIDE=1: start now, beside evidence_lane.sh (both niced: interactive work still gets a core first).
#   PARALLEL (default 1): runs of a grid at once (2: both cores once evidence_lane.sh is done).
set -euo pipefail
parallel="${PARALLEL:-1}"
case "$parallel" in 1|2) ;; *) echo "$(basename "$0"): PARALLEL must be 1 or 2, got $parallel" >&2; exit 2;; esac
here="$(cd "$(dirname "$0")" && pwd)"
runs="${RUNS:-$HOME/trama-runs/surcomb4_1M_baselines}"
trama=${TRAMA:-$HOME/trama-exp-baselines/.venv/bin/trama}
[ -x "$trama" ] || { echo "baselines_lane.sh: no trama at $trama (set TRAMA or make the frozen clone)" >&2; exit 2; }
done_dir="${RESULTS:-$here}/surcomb4_1000000/runs/surcomb4"
# grid, and its runs' names under done_dir: a grid whose every model is committed there is skipped
queue=(
  "$here/surcomb4_1000000/grids/later_baselines_seeds01.yaml rode/rode_seed0,rode/rode_seed1,ldsa/ldsa_seed0,ldsa/ldsa_seed1,riskq/riskq_seed0,riskq/riskq_seed1"
  "$here/surcomb4_1000000/grids/maser_seed1.yaml maser/maser_seed1"
  "$here/surcomb4_1000000/grids/updet_seeds01.yaml updet/updet_seed0,updet/updet_seed1"
)
for item in "${queue[@]}"; do
  read -r grid names <<<"$item"
  [ -f "$grid" ] || { echo "baselines_lane.sh: no grid $grid" >&2; exit 2; }
done
committed() { local name; for name in ${1//,/ }; do [ -f "$done_dir/$name/model.pt" ] || return 1; done; }
cd "$HOME"
[ "${ALONGSIDE:-0}" = 1 ] || while pgrep -f evidence_lane.sh > /dev/null; do sleep 300; done
echo "$(date -u +%FT%TZ) lane: training with $trama ($(git -C "$(dirname "$trama")/../.." rev-parse --short HEAD 2>/dev/null || echo '?'))"
for item in "${queue[@]}"; do
  read -r grid names <<<"$item"
  if committed "$names"; then echo "$(date -u +%FT%TZ) lane: $(basename "$grid"): committed in $done_dir, skipped"; continue; fi
  echo "$(date -u +%FT%TZ) lane: $grid -> $runs"
  nice -n 19 "$trama" sweep "$grid" --runs-dir "$runs" --parallel "$parallel" --threads-per-run 1
done
echo "$(date -u +%FT%TZ) lane: all done"
