#!/usr/bin/env bash
# A first reproduction on the embedded simulator (NOT StarCraft II), at a reduced budget:
# surcomb4 with trama, qplex and qmix, 3 seeds each, two runs at a time (one per core, one thread each),
# then OOD evaluation on id + ood1..ood5 (50 episodes per model and task), learning curves,
# cumulative return and the OOD tables. Usage: bash results/reproduce.sh [T_MAX] (default 100000).
#
# Budget adaptation (the only departures from the defaults, all schedules, no tuning): with 1e5 steps the
# default clustering start (1e5 steps, >= 1000 index sequences) would never be reached, so TRAMA clusters
# from 3e4 steps on >= 500 sequences; everything else is the paper's / the defaults.
set -euo pipefail
cd "$(dirname "$0")/.."
T_MAX=${1:-100000}
RUNS=results/runs
OUT=results/surcomb4_${T_MAX}
export OMP_NUM_THREADS=1 RUNS T_MAX OUT

train_one() {  # METHOD SEED: train, or resume a run an earlier call left unfinished
  local method=$1 seed=$2 extra=()
  local dir="$RUNS/surcomb4/$method/${method}_seed$seed"
  if [ "$method" = trama ]; then
    extra=(--set trama.cluster_start_t_env=30000 --set trama.cluster_min_samples=500)
  fi
  if [ -d "$dir" ]; then
    .venv/bin/trama train --resume "$dir" --t-max "$T_MAX"
  else
    .venv/bin/trama train surcomb4 --method "$method" --seed "$seed" --t-max "$T_MAX" --runs-dir "$RUNS" "${extra[@]}"
  fi > "$OUT/logs/${method}_seed$seed.log" 2>&1
}
export -f train_one
mkdir -p "$OUT/logs"
for seed in 0 1 2; do printf '%s %s\n' trama "$seed" qplex "$seed" qmix "$seed"; done |
  xargs -P 2 -L 1 bash -c 'train_one "$0" "$1"'

.venv/bin/trama ood-eval "$RUNS/surcomb4" --tasks id,ood1..ood5 --episodes 50 --out "$OUT/ood_eval"
.venv/bin/trama plot learning-curves "$RUNS/surcomb4" --band std --out "$OUT/figures"
.venv/bin/trama plot cumulative-return "$RUNS/surcomb4" --out "$OUT/figures"
.venv/bin/trama plot prediction-accuracy "$RUNS/surcomb4" --t-env "$((T_MAX / 2000))k,$((T_MAX / 1000))k" --out "$OUT/figures"
.venv/bin/trama table training-time "$RUNS/surcomb4" --out "$OUT/tables"
.venv/bin/trama table prediction-accuracy "$RUNS/surcomb4" --t-env "$((T_MAX / 2000))k,$((T_MAX / 1000))k" --out "$OUT/tables"
