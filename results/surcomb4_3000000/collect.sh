#!/usr/bin/env bash
# Issue 25's results at one budget from whatever runs have reached it. Safe to rerun at any time, also while
# ../evidence_lane.sh trains. For every run folder under RUNS_1M and RUNS_3M (surcomb4/<method>/<run>/) whose
# checkpoints reach BUDGET:
#   1. the first checkpoint at or past BUDGET becomes a model file (`trama export-model RUN --checkpoint STEP`);
#   2. its summary goes to runs_<budget>/surcomb4/<method>/<run>/ next to this file: config.yaml, run.json,
#      metrics.csv cut at that step, model.pt;
#   3. the summary is evaluated from its model (`trama ood-eval SUMMARY --checkpoint model`, 50 episodes per task,
#      eval seed 0): TRAMA runs with every class input (predicted, random, matched-random, oracle and the forced
#      classes), the constant-class ablation and QPLEX with the predicted one (their class input is inert or
#      absent); a summary that has its rows already is not evaluated again;
#   4. tables_<budget>/ is rebuilt from the summaries alone: `trama table ood` (the forced-class matrix
#      included), `trama table prediction-accuracy`, the learning curves to the budget (`trama plot
#      learning-curves`), and beside_paper.md: ours beside the paper's OOD tables and its prediction-accuracy
#      row at the same t_env (../surcomb4_1000000/beside_paper.py, paper_numbers.csv there).
# Usage: bash results/surcomb4_3000000/collect.sh 1M|3M [--dry-run | --from-models]
#   --from-models: from a clone, no run folders needed: every committed summary under runs_<budget>/ that holds
#   a model.pt is evaluated again from it (its eval rows rewritten, as step 3 evaluates), then step 4.
#   RUNS_1M (default ~/trama-runs/surcomb4_1M), RUNS_3M (default ~/trama-runs/surcomb4_3M), TRAMA (default trama),
#   EPISODES (50), REPS (50000), FROZEN (the commits a run may have trained at; see README "What runs"),
#   RESULTS_DIR (default: this file's folder; where runs_<budget>/ and tables_<budget>/ go).
# A run whose run.json names another commit is refused: it was not trained by the frozen clone.
set -euo pipefail
shopt -s nullglob
here="$(cd "$(dirname "$0")" && pwd)"
out="${RESULTS_DIR:-$here}"
trama=${TRAMA:-trama}
episodes=${EPISODES:-50}
reps=${REPS:-50000}
tasks="id,ood1..ood5"
frozen=${FROZEN:-0281ae7 552ec3d}
case "${1:-}" in
  1M) budget=1000000 ;;
  3M) budget=3000000 ;;
  *) echo "collect.sh: say the budget, 1M or 3M; usage: bash collect.sh 1M|3M [--dry-run]" >&2; exit 2 ;;
esac
label=$1
dry=0
from_models=0
case "${2:-}" in
  "") ;;
  --dry-run) dry=1 ;;
  --from-models) from_models=1 ;;
  *) echo "collect.sh: unknown argument '$2'; usage: bash collect.sh 1M|3M [--dry-run | --from-models]" >&2; exit 2 ;;
esac
dest_root="$out/runs_$label/surcomb4"
# step 3 for one summary: TRAMA models with every class input, the rest (their class input inert or absent)
# with the predicted one
evaluate() {
  local dest=$1 method=$2 name=$3 modes=predicted
  [[ $method == trama && $name != *constant-class* ]] && modes=predicted,random,matched-random,oracle,fixed
  $trama ood-eval "$dest" --tasks "$tasks" --episodes "$episodes" --checkpoint model --class-input "$modes" \
    --out "$(mktemp -d)" --reps 2000
}
found=0
if [ "$from_models" = 1 ]; then
  for model in "$dest_root"/*/*/model.pt; do
    dest=$(dirname "$model")
    echo "ood-eval from $model"
    evaluate "$dest" "$(basename "$(dirname "$dest")")" "$(basename "$dest")"
    found=$((found + 1))
  done
fi
[ "$from_models" = 1 ] || for run in "${RUNS_1M:-$HOME/trama-runs/surcomb4_1M}"/surcomb4/*/*/ "${RUNS_3M:-$HOME/trama-runs/surcomb4_3M}"/surcomb4/*/*/; do
  run=${run%/}
  step=""
  for s in $(ls "$run/checkpoints" 2>/dev/null | grep -E '^[0-9]+$' | sort -n); do
    if [ "$s" -ge "$budget" ]; then step=$s; break; fi
  done
  [ -n "$step" ] || continue
  # every session's commit (a resume records its own), and no session from a modified tree
  commits=$(python3 -c 'import json, sys
info = json.load(open(sys.argv[1]))
sessions = info.get("commands", [])
print(" ".join(sorted({(info["git_commit"] or "?")[:7]} | {(s.get("git_commit") or "?")[:7] for s in sessions if "git_commit" in s}
                 | {"dirty" for s in sessions if s.get("git_dirty")})))' "$run/run.json")
  for commit in $commits; do
    if [[ " $frozen " != *" $commit "* ]]; then
      echo "collect.sh: $run trained at $commit, not at a frozen commit ($frozen); not collected" >&2
      exit 2
    fi
  done
  found=$((found + 1))
  method=$(basename "$(dirname "$run")")
  name=$(basename "$run")
  dest="$dest_root/$method/$name"
  echo "$name: checkpoint $step -> $dest"
  [ "$dry" = 1 ] && continue
  mkdir -p "$dest/eval"
  if [ ! -f "$dest/model.pt" ]; then
    $trama export-model "$run" --checkpoint "$step" --out "$dest/model.pt"
    cp "$run/config.yaml" "$run/run.json" "$dest/"
    awk -F, -v s="$step" 'NR == 1 || $1 <= s' "$run/metrics.csv" > "$dest/metrics.csv"
  fi
  rows=("$dest"/eval/ood_*.csv)
  [ ${#rows[@]} -ge 6 ] || evaluate "$dest" "$method" "$name"
done
echo "$found runs at $label"
[ "$dry" = 1 ] || [ "$found" = 0 ] && exit 0
new="$out/.collect_$label.new"
rm -rf -- "$new"
mkdir -p "$new"
$trama table ood "$dest_root" --tasks "$tasks" --reps "$reps" --eval-glob '*ood_*.csv' --out "$new"
$trama table prediction-accuracy "$dest_root" --t-env "$label" --out "$new" || true  # TRAMA runs only
$trama plot learning-curves "$dest_root" --band std --out "$new"
python3 "$here/../surcomb4_1000000/beside_paper.py" "$out" --tables "$new" --budget "$label"
rm -rf -- "$out/tables_$label"
mv "$new" "$out/tables_$label"
echo "wrote $out/tables_$label from the summaries in $dest_root"
