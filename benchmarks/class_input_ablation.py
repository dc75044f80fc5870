"""Do trained TRAMA policies use their trajectory-class input? Two measurements on the same models.

1. Returns (from the eval rows `trama ood-eval --class-input predicted,random` wrote): per model and task,
   the mean return with pi_zeta's class as input minus the mean return with a uniform random class per agent
   and episode; per preset and task the mean over models, and over all tasks with a bootstrap CI over models.
2. Sensitivity (from each run's latest checkpoint): greedy episodes of each task are replayed with the agents'
   class input replaced by one class k for the whole episode, every k in turn, the observations kept; the share
   of agent-steps with a choice (and a class other than k) whose greedy action then differs from the one taken.
   0 means the Q-network ignores the class input; a policy that switched behaviour by class would change many.

    .venv/bin/python benchmarks/class_input_ablation.py ~/trama-runs/surcomb4_1M/surcomb4/trama/* \
        --tasks id,ood1..ood5 --out results/surcomb4_1000000/class_input
"""

from __future__ import annotations

import argparse
import io
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from report_files import write_report

from trama_cli.analysis.runs_index import find_runs, model_groups, ood_eval_file
from trama_cli.analysis.specs import parse_task_spec, resolve_for_run
from trama_cli.analysis.stats import MIN_MODELS_FOR_CI
from trama_cli.analysis.tables import counted
from trama_cli.learn.build import derive_seed
from trama_cli.learn.evaluate import load_policy
from trama_cli.learn.learner import batch_agent_inputs
from trama_cli.learn.runner import run_episodes
from trama_cli.methods.trama import CLASS_FIELD, TramaMethod
from trama_cli.nets.agent import IndexedExtra
from trama_cli.runs import atomic_write_text


def return_gaps(runs: list, tasks: list[str]) -> pd.DataFrame:
    """One row per (run, task) with both eval files: mean return predicted, random, and their difference."""
    group_of = model_groups(runs)
    rows = []
    for run in runs:
        for task in resolve_for_run(tasks, run.task):
            files = [run.path / "eval" / ood_eval_file(task, mode) for mode in ("predicted", "random")]
            if not all(f.is_file() for f in files):
                continue
            predicted, randomised = (float(pd.read_csv(f)["return"].mean()) for f in files)
            rows.append({"label": group_of[run.path], "run": run.path.name, "task": task, "predicted": predicted,
                         "random": randomised, "gap": predicted - randomised})
    return pd.DataFrame(rows)


def bootstrap_mean_gap(gaps: pd.DataFrame, reps: int = 20_000, seed: int = 0) -> tuple[float, float, float]:
    """Mean gap over models x tasks and its 95% CI, resampling models (each with all its tasks)."""
    per_model = gaps.groupby("run")["gap"].mean().to_numpy()
    rng = np.random.default_rng(seed)
    means = per_model[rng.integers(len(per_model), size=(reps, len(per_model)))].mean(1)
    return float(gaps["gap"].mean()), float(np.quantile(means, 0.025)), float(np.quantile(means, 0.975))


def action_changes(run_dir: Path, task: str, episodes: int, seed: int) -> dict[str, float]:
    """Greedy episodes of `task`; the share of agent-steps with a choice whose greedy action changes when
    every agent's class input is class k for the whole episode, where k is not the class it acted on (mean over
    k and the largest k's)."""
    policy = load_policy(run_dir, task, episodes, seed)
    method, agent = policy.method, policy.agent
    if not isinstance(method, TramaMethod):
        raise SystemExit(f"{run_dir} is a {policy.cfg.method} run; pass TRAMA runs")
    generator = torch.Generator().manual_seed(derive_seed(seed, "explore"))
    with torch.no_grad():
        batch, _ = run_episodes(policy.env, agent, method, epsilon=0.0, test=True, generator=generator,
                                timeout_is_terminal=policy.cfg.learner.timeout_is_terminal)
        base = batch_agent_inputs(batch, agent.n_actions)[:, :-1]  # [B, T, A, F]: the steps acted on
        b, t, a = base.shape[:3]
        h0 = agent.initial_state(b * a, base.device).view(b, a, agent.hidden_dim)
        table = method.class_repr.table(base.device)
        # agent-steps with a choice to make (a dead agent's only action is no-op)
        acting = batch.filled[..., None].expand(b, t, a) & (batch.avail[:, :-1].sum(-1) > 1)

        def greedy(classes: torch.Tensor) -> torch.Tensor:
            q, _ = agent.unroll(base, h0, extra=IndexedExtra(table, classes))
            return q.masked_fill(~batch.avail[:, :-1], -torch.inf).argmax(-1)

        recorded = batch.fields[CLASS_FIELD][:, :t].long().clamp(min=0)
        taken = greedy(recorded)
        replayed = float((taken == batch.actions.long())[acting].float().mean())
        if replayed < 0.99:  # the unrolled network is the one that acted (up to float ties)
            raise RuntimeError(f"{run_dir}: replaying the recorded classes gives the actions taken at {replayed:.3f}")
        shares = []
        for k in range(method.n_cl):  # counted where k is not the class the agent acted on
            other = acting & (recorded != k)
            shares.append(float((greedy(torch.full_like(taken, k)) != taken)[other].float().mean()))
    return {"changed_mean": float(np.mean(shares)), "changed_max": float(np.max(shares)),
            "agent_steps": int(acting.sum()), "replayed": replayed}


def markdown(gaps: pd.DataFrame, changes: pd.DataFrame, reps: int) -> str:
    lines = []
    if not gaps.empty:
        wide = gaps.pivot_table(index="task", columns="label", values="gap", sort=False)
        lines += ["Return with pi_zeta's class minus return with a random class (mean over models; > 0: the "
                  "class input helps):", "", "| task | " + " | ".join(wide.columns) + " |",
                  "|---|" + ":-:|" * len(wide.columns)]
        lines += [f"| {task} | " + " | ".join(f"{v:+.3f}" for v in row) + " |" for task, row in wide.iterrows()]
        lines += ["", f"Over all tasks (95% CI, models resampled, {reps} reps):", "",
                  "| preset | models | predicted | random | gap | 95% CI |", "|---|--:|--:|--:|--:|:-:|"]
        for label, group in gaps.groupby("label", sort=False):
            mean, lo, hi = bootstrap_mean_gap(group, reps)
            models = group["run"].nunique()
            # Below MIN_MODELS_FOR_CI models a bootstrap CI says more than the models can (analysis/stats.py).
            ci = f"[{lo:+.3f}, {hi:+.3f}]" if models >= MIN_MODELS_FOR_CI else f"- (no CI: {counted(models, models, 'model')})"
            lines.append(f"| {label} | {models} | {group['predicted'].mean():.3f} | "
                         f"{group['random'].mean():.3f} | {mean:+.3f} | {ci} |")
    if not changes.empty:
        wide = changes.pivot_table(index="task", columns="run", values="changed_mean", sort=False)
        lines += ["", "Share of agent-steps whose greedy action changes when the class input is another class for "
                  "the whole episode (agent-steps with more than one available action; mean over the classes, the "
                  "largest in the CSV):", "",
                  "| task | " + " | ".join(wide.columns) + " |", "|---|" + ":-:|" * len(wide.columns)]
        lines += [f"| {task} | " + " | ".join(f"{v:.3f}" for v in row) + " |" for task, row in wide.iterrows()]
    return "\n".join(lines) + "\n"


def rebuild_summary(folder: Path, reps: int, argv: list[str]) -> None:
    """summary.md again from the CSVs in `folder`, headed by the command that measured them (its first line) and
    the one that rebuilt the tables."""
    files = [folder / "return_gaps.csv", folder / "action_changes.csv", folder / "summary.md"]
    missing = [f.name for f in files if not f.is_file()]
    if missing:
        raise SystemExit(f"class_input_ablation.py: {folder} has no {', '.join(missing)} to rebuild from")
    measured = files[2].read_text().splitlines()[0]
    summary = markdown(pd.read_csv(files[0]), pd.read_csv(files[1]), reps)
    rebuilt = "`python benchmarks/class_input_ablation.py " + " ".join(argv) + "`"
    atomic_write_text(files[2], f"{measured}\n\nTables rebuilt from its CSVs by {rebuilt}.\n\n" + summary)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="*", type=Path, help="TRAMA run folders (or folders above them)")
    p.add_argument("--from-csv", type=Path, default=None, metavar="DIR",
                   help="rebuild DIR/summary.md from the return_gaps.csv and action_changes.csv an earlier run left "
                        "there (no runs needed; the CSVs and the command that made them are kept)")
    p.add_argument("--tasks", default="id,ood1..ood5", help="task SPEC (default id,ood1..ood5)")
    p.add_argument("--episodes", type=int, default=32, help="greedy episodes per run and task for the sensitivity")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed")
    p.add_argument("--reps", type=int, default=20_000, help="bootstrap resamples")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    if args.from_csv is not None:
        rebuild_summary(args.from_csv, args.reps, argv if argv is not None else sys.argv[1:])
        return
    torch.set_num_threads(1)
    runs = [r for r in find_runs(args.runs) if r.method == "trama"] if args.runs else []
    if not runs:
        raise SystemExit("no TRAMA runs among the given folders")
    tasks = parse_task_spec(args.tasks)
    gaps = return_gaps(runs, tasks)
    changes = pd.DataFrame([{"run": r.path.name, "task": task, **action_changes(r.path, task, args.episodes, args.seed)}
                            for r in runs for task in resolve_for_run(tasks, r.task)])
    summary = markdown(gaps, changes, args.reps)
    files = {"return_gaps.csv": gaps.to_csv(index=False, float_format="%.6g"),
             "action_changes.csv": changes.to_csv(index=False, float_format="%.6g")}
    buf = io.StringIO()
    changes.to_csv(buf, index=False, float_format="%.4g")
    print(buf.getvalue() + "\n" + summary, flush=True)
    if args.out is not None:
        write_report(args.out, "class_input_ablation.py", argv or sys.argv[1:], files, summary)


if __name__ == "__main__":
    main()
