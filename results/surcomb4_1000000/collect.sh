#!/usr/bin/env bash
# Issue 13's results from whatever runs have finished: the partial tables while the experiment goes on, the
# final ones once it is done. Safe to rerun at any time, also while run_experiment.sh is training.
#   1. finds the finished runs (`trama sweep status --json` of every sweep under RUNS_DIR/sweeps);
#   2. evaluates each finished run once: `trama ood-eval RUN --tasks id,ood1..ood5 --episodes 50` (its rows go
#      to RUN/eval/ood_<task>.csv; a run that has all six files is not evaluated again);
#   3. copies each finished run's summary (config.yaml, run.json, metrics.csv, eval/*.csv; no checkpoints)
#      to runs/surcomb4/<method>/<run>/ next to this file;
#   2b. evaluates each finished TRAMA run once more with a random class input (`--class-input random`, rows in
#      RUN/eval/class-random_ood_<task>.csv) and writes class_input/ (benchmarks/class_input_ablation.py:
#      return with the predicted minus a random class, and how many greedy actions the class input changes;
#      this step reads the runs' checkpoints, so it needs RUNS_DIR);
#   4. rewrites tables/ and figures/ next to this file from those summaries alone, so anyone can redo them
#      from a clone: `trama table ood|training-time|prediction-accuracy`, `trama plot learning-curves|
#      cumulative-return|task-returns|prediction-accuracy|clustering`, and tables/beside_paper.md (ours beside
#      the paper's numbers, paper_numbers.csv).
#   3b. writes each finished run's model file (`trama export-model RUN`: the greedy policy, well under 1 MB) and
#      commits it as runs/surcomb4/<method>/<run>/model.pt beside the summary;
# Usage: bash results/surcomb4_1000000/collect.sh [--dry-run | --tables-only | --from-models]
#   --dry-run: print the finished runs and stop; --tables-only: step 4 alone, from the committed summaries (no
#   RUNS_DIR needed: what a clone can redo; class_input/ is kept as it is, since it needs the checkpoints);
#   --from-models: from a clone, re-evaluate every committed summary that holds a model.pt (its eval rows are
#   rewritten by `trama ood-eval SUMMARY --checkpoint model`, as step 2 and 2b would), then step 4.
#   RUNS_DIR (default ~/trama-runs/surcomb4_1M), TRAMA (default: trama), EPISODES (50), REPS (50000),
#   RESULTS_DIR (default: the folder of this script; where runs/, tables/ and figures/ go), PYTHON (default
#   python3: the interpreter with trama_cli for the class-input script).
set -euo pipefail
shopt -s nullglob
here="${RESULTS_DIR:-$(cd "$(dirname "$0")" && pwd)}"
runs="${RUNS_DIR:-$HOME/trama-runs/surcomb4_1M}"
trama=${TRAMA:-trama}
episodes=${EPISODES:-50}
reps=${REPS:-50000}
tasks="id,ood1..ood5"
dry=0
tables_only=0
from_models=0
case "${1:-}" in
  "") ;;
  --dry-run) dry=1 ;;
  --tables-only) tables_only=1 ;;
  --from-models) tables_only=1; from_models=1 ;;
  *) echo "collect.sh: unknown argument '$1'; usage: bash collect.sh [--dry-run | --tables-only | --from-models]" >&2; exit 2 ;;
esac
[ "$tables_only" = 1 ] || [ -d "$runs/sweeps" ] || { echo "collect.sh: no sweeps under $runs (set RUNS_DIR)" >&2; exit 2; }

finished=()
[ "$tables_only" = 1 ] && runs="$(mktemp -d)" && mkdir "$runs/sweeps"  # no run to evaluate: summaries only
for sweep in "$runs"/sweeps/*/; do
  while IFS= read -r path; do finished+=("$path"); done < <(
    $trama sweep status "$sweep" --json |
      python3 -c 'import json, sys; [print(r["path"]) for r in json.load(sys.stdin)["runs"] if r["state"] == "done"]')
done
echo "${#finished[@]} finished runs under $runs"
[ ${#finished[@]} -gt 0 ] || [ "$tables_only" = 1 ] || exit 0
printf '  %s\n' "${finished[@]}"
[ "$dry" = 1 ] && exit 0

for run in "${finished[@]}"; do
  rows=("$run"/eval/ood_*.csv)
  if [ ${#rows[@]} -lt 6 ]; then
    echo "ood-eval $run"
    $trama ood-eval "$run" --tasks "$tasks" --episodes "$episodes" --out "$runs/ood_eval/$(basename "$run")" --reps 2000
  fi
  random_rows=("$run"/eval/class-random_ood_*.csv)
  if [[ $run == */trama/* ]] && [ ${#random_rows[@]} -lt 6 ]; then  # the class-input ablation, same models
    echo "ood-eval --class-input random $run"
    $trama ood-eval "$run" --tasks "$tasks" --episodes "$episodes" --class-input random \
      --out "$runs/ood_eval/$(basename "$run")_class-random" --reps 2000
  fi
  rel=${run#"$runs"/}
  dest="$here/runs/$rel"
  mkdir -p "$dest/eval"
  $trama export-model "$run"
  cp "$run/config.yaml" "$run/run.json" "$run/metrics.csv" "$run/model.pt" "$dest/"
  cp "$run"/eval/*.csv "$dest/eval/"
done

if [ "$from_models" = 1 ]; then  # the committed models, evaluated as steps 2 and 2b evaluate the runs
  for model in "$here"/runs/surcomb4/*/*/model.pt; do
    summary="$(dirname "$model")"
    echo "ood-eval from $model"
    $trama ood-eval "$summary" --tasks "$tasks" --episodes "$episodes" --checkpoint model \
      --out "$(mktemp -d)" --reps 2000
    if [[ $summary == */trama/* ]]; then
      $trama ood-eval "$summary" --tasks "$tasks" --episodes "$episodes" --checkpoint model --class-input random \
        --out "$(mktemp -d)" --reps 2000
    fi
  done
fi

# Tables and figures are rebuilt whole in a scratch folder and swapped in at the end, so a failed step leaves
# the previous ones as they were and no file of an older naming lingers.
summaries="$here/runs/surcomb4"
new="$here/.collect.new"
rm -rf -- "$new"
mkdir -p "$new/tables" "$new/figures"
$trama table ood "$summaries" --tasks "$tasks" --reps "$reps" --out "$new/tables"
$trama table training-time "$summaries" --out "$new/tables"
$trama plot learning-curves "$summaries" --band std --out "$new/figures"
$trama plot cumulative-return "$summaries" --out "$new/figures"
$trama plot task-returns "$summaries" --band std --smooth 5 --out "$new/figures"  # per-combination returns are noisy: 5-test moving average
if compgen -G "$summaries/trama/*/config.yaml" > /dev/null; then  # TRAMA's predictor and clustering only
  $trama table prediction-accuracy "$summaries" --t-env 1M --out "$new/tables"
  $trama plot prediction-accuracy "$summaries" --t-env 1M --out "$new/figures"
  $trama plot clustering "$summaries" --out "$new/figures"
fi
$trama export "$summaries" --out "$new/tables/marl_eval.json"  # for marl-eval / rliable (README: "Export")
python3 "$(dirname "$0")/beside_paper.py" "$new"
trama_runs=(); for run in "${finished[@]}"; do [[ $run == */trama/* ]] && trama_runs+=("$run"); done
if [ ${#trama_runs[@]} -gt 0 ]; then  # needs the checkpoints: RUNS_DIR's runs, not the summaries
  mkdir -p "$new/class_input"
  ${PYTHON:-python3} "$(dirname "$0")/../../benchmarks/class_input_ablation.py" "${trama_runs[@]}" --tasks "$tasks" \
    --out "$new/class_input" > /dev/null
  # the command line in its summary, as one would type it here
  sed -i "1s|$new/class_input|results/surcomb4_1000000/class_input|; 1s|$runs/|\$RUNS_DIR/|g" "$new/class_input/summary.md"
fi
for sub in tables figures class_input; do
  [ -d "$new/$sub" ] || continue
  rm -rf -- "${here:?}/$sub"
  mv "$new/$sub" "$here/$sub"
done
rmdir "$new"
if [ "$tables_only" = 1 ]; then
  echo "wrote $here/tables and $here/figures from the committed summaries in $summaries"
else
  echo "wrote $here/tables and $here/figures from ${#finished[@]} finished runs"
fi
