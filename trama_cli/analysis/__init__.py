"""Analysis of run folders: statistics, the paper's tables and figures, the reports of `trama cluster`.

The reports layer: it reads run folders and may run the core (learn/, trama/) on them; the core never
imports it.

runs_index   find run folders, read config.yaml / run.json / metrics.csv / eval/*.csv, group by label
specs        task SPEC parser (`ood1..ood5`, `id,ood1,ood3`) and t_env lists (`1M,3M,5M`)
stats        mean ± std, sem, IQM, optimality gap, bootstrap CIs over whole models, P(X > Y), permutation p
curves       align runs on t_env, mean with a std / sem / bootstrap-CI band, normalised cumulative return
max_return   the maximum test return of a task (cumulative-return normaliser); task_facts reads the registry
tables       Table -> CSV, Markdown, LaTeX, best per row marked *, statistic stated
ood, ood_report      OOD tables, predictor confidence / flagged-OOD share, IQM and P(X>Y) summaries
plots, pred_accuracy, embedding, cost_tables   the `trama plot` / `trama table` kinds
figures, outputs     matplotlib figures (Agg, no pyplot) and atomic writers
step_labels          env-step counts as 1M / 475k, in table names, row labels and t_env axis ticks
export               `trama export`: merged metrics CSV, marl-eval JSON
cluster_report       `trama cluster`: greedy episodes of a TRAMA run, embedded, clustered and written
"""
