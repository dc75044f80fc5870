"""Clustering quality under `--preset paper` and `--preset released` (issue 13 §1).

For each preset, one TRAMA run on the same task and seed is trained (the ordinary training loop, in a
scratch runs folder) until its N-th accepted clustering. At every clustering round it reports what
`trama train` logs there: the codebook codes in use over the M clustered index sequences, ARI and NMI of the
K-means labels against the true unit combinations (the env's task ids, which nothing an agent sees depends
on), the share of labels kept from the previous clustering, and whether the round was accepted.

    # full scale, the paper's schedule (first clustering at 100k env steps, then every 500 episodes):
    .venv/bin/python benchmarks/clustering_quality.py --out results/clustering_quality/full
    # to 200k env steps, every round on the way:
    .venv/bin/python benchmarks/clustering_quality.py --clusterings 0 --t-max 200000
    # a few minutes: everything earlier and smaller
    .venv/bin/python benchmarks/clustering_quality.py --cluster-start 6000 --cluster-every 100 \
        --min-samples 150 --vq-every-update-until 3000 --out results/clustering_quality/small
    # no training: the same table from finished (or running) TRAMA runs, e.g. issue 13's 1M runs
    .venv/bin/python benchmarks/clustering_quality.py --from-runs ~/trama-runs/surcomb4_1M/surcomb4/trama/*_seed0

Before training it prints the expected env steps and minutes; while training, the measured rate and an
estimate of what is left. Writes (with --out) clustering_quality.csv and summary.md, atomically.
"""

from __future__ import annotations

import argparse
import csv
import io
import shlex
import sys
import tempfile
import time
from pathlib import Path

import torch

from trama_cli import schema
from trama_cli.allocator import keep_freed_memory
from trama_cli.cli.train import resolve_new_config
from trama_cli.learn.build import default_env_factory
from trama_cli.learn.counters import Counters
from trama_cli.learn.loop import train
from trama_cli.presets import PRESETS
from trama_cli.runs import RunFolder, atomic_write_text, read_metrics

COLUMNS = ["preset", "round", "t_env", "episode", "wall_s", "accepted", "codes_in_use", "ari", "nmi",
           "labels_kept", "silhouette"]
KEYS = {  # column -> metrics.csv key logged at each clustering round
    "accepted": schema.CLUSTER_ACCEPTED,
    "codes_in_use": schema.CLUSTER_CODES_IN_USE,
    "ari": schema.CLUSTER_ARI,
    "nmi": schema.CLUSTER_NMI,
    "labels_kept": schema.CLUSTER_PRESERVED,
    "silhouette": schema.CLUSTER_SILHOUETTE,
}
MAX_EPISODE_STEPS = 200  # surcomb tasks' time limit: bounds the env steps n_psi episodes can take


def expected_env_steps(args: argparse.Namespace, preset: str) -> int:
    """Env steps until the N-th clustering if episodes last --episode-steps (t_max when N = 0)."""
    if args.clusterings == 0:
        return args.t_max
    gap = args.cluster_every * args.episode_steps
    t_interval = 50_000 if preset == "released" else None  # the released preset's cluster_interval_t_env
    if t_interval is not None:
        gap = min(gap, t_interval)
    return min(args.t_max, args.cluster_start + (args.clusterings - 1) * gap)


def overrides_for(args: argparse.Namespace, preset: str) -> list[str]:
    out = [
        f"trama.cluster_start_t_env={args.cluster_start}",
        f"trama.cluster_interval_episodes={args.cluster_every}",
        f"trama.cluster_min_samples={args.min_samples}",
        f"trama.cluster_max_samples={args.max_samples}",
        # test runs and checkpoints only cost time here: one test at t_env 0, no checkpoint before the end
        "test.interval_steps=1000000000",
        f"test.episodes={args.test_episodes}",
        "checkpoint.interval_steps=1000000000",
        "checkpoint.save_buffer=false",
    ]
    if preset == "released" and args.vq_every_update_until is not None:
        out.append(f"trama.vqvae_every_update_until_t_env={args.vq_every_update_until}")
    return out + list(args.set)


def cluster_rounds(metrics: list[dict[str, str]], preset: str) -> list[dict[str, object]]:
    """One record per clustering round (the rows logged at one t_env with a cluster/accepted key)."""
    by_t: dict[int, dict[str, object]] = {}
    for r in metrics:
        if r["key"].startswith("cluster/"):
            rec = by_t.setdefault(int(r["t_env"]), {"t_env": int(r["t_env"]), "episode": int(r["episode"]),
                                                     "wall_s": float(r["wall_s"])})
            rec[r["key"]] = float(r["value"])
    out = []
    for i, rec in enumerate(sorted(by_t.values(), key=lambda x: x["t_env"]), start=1):
        row: dict[str, object] = {"preset": preset, "round": i, "t_env": rec["t_env"], "episode": rec["episode"],
                                  "wall_s": rec["wall_s"]}
        row.update({col: rec.get(key, float("nan")) for col, key in KEYS.items()})
        out.append(row)
    return out


class StopAfterClusterings:
    """`should_stop` for train(): stop after the N-th accepted clustering; print progress every minute."""

    def __init__(self, run: RunFolder, n: int, cluster_start: int, expected: int, label: str) -> None:
        self.run, self.n, self.cluster_start, self.expected, self.label = run, n, cluster_start, expected, label
        self.t0 = self.last_print = time.monotonic()

    def accepted(self) -> int:
        return sum(1 for r in read_metrics(self.run.metrics_path)
                   if r["key"] == schema.CLUSTER_ACCEPTED and float(r["value"]) == 1.0)

    def __call__(self, counters: Counters) -> bool:
        now = time.monotonic()
        if now - self.last_print >= 60:
            self.last_print = now
            rate = counters.t_env / max(now - self.t0, 1e-9)
            left = max(self.expected - counters.t_env, 0) / max(rate, 1e-9)
            print(f"# {self.label}: t_env {counters.t_env:,}, {rate:.0f} env-steps/s, "
                  f"about {left / 60:.1f} min left", file=sys.stderr, flush=True)
        return self.n > 0 and counters.t_env >= self.cluster_start and self.accepted() >= self.n


def from_runs(paths: list[Path], n: int) -> list[dict[str, object]]:
    """The first n clustering rounds (0 = all) that trained runs logged, labelled by their preset (and seed
    when a preset has several runs)."""
    import yaml

    configs = []
    for path in paths:
        config = path / "config.yaml"
        if not config.is_file() or not (path / "metrics.csv").is_file():
            raise SystemExit(f"clustering_quality.py: {path} is not a run folder (no config.yaml or metrics.csv)")
        configs.append(yaml.safe_load(config.read_text()))
    presets = [c.get("preset") or "paper" for c in configs]
    rows: list[dict[str, object]] = []
    for path, cfg, preset in zip(paths, configs, presets, strict=True):
        if cfg.get("method") != "trama":
            raise SystemExit(f"clustering_quality.py: {path} is a {cfg.get('method')} run; pass TRAMA runs")
        label = preset if presets.count(preset) == 1 else f"{preset} (seed {cfg.get('seed')})"
        rounds = cluster_rounds(read_metrics(path / "metrics.csv"), label)
        rows += rounds[:n] if n > 0 else rounds
    return rows


def run_preset(args: argparse.Namespace, preset: str, runs_root: Path) -> list[dict[str, object]]:
    cfg = resolve_new_config(args.task, "trama", args.seed, args.t_max, args.batch_envs,
                             overrides_for(args, preset), preset=preset)
    run = RunFolder.create(runs_root / preset, cfg, command=sys.argv)
    stop = StopAfterClusterings(run, args.clusterings, args.cluster_start, expected_env_steps(args, preset), preset)
    train(cfg, run, default_env_factory(cfg.env.backend), should_stop=stop)
    return cluster_rounds(read_metrics(run.metrics_path), preset)


def to_csv(rows: list[dict[str, object]]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def to_markdown(rows: list[dict[str, object]]) -> str:
    def fmt(v: object) -> str:
        return f"{v:.3f}" if isinstance(v, float) and v == v else ("-" if isinstance(v, float) else str(v))

    cols = ["preset", "round", "t_env", "accepted", "codes_in_use", "ari", "nmi", "labels_kept"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        cells = [fmt(r[c]) for c in cols]
        cells[4] = str(int(r["codes_in_use"])) if r["codes_in_use"] == r["codes_in_use"] else "-"
        cells[3] = "yes" if r["accepted"] == 1.0 else "no"
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--task", default="surcomb4")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--presets", default=",".join(PRESETS), help="comma-separated (default: all)")
    p.add_argument("--cluster-start", type=int, default=100_000, help="trama.cluster_start_t_env (default 100000)")
    p.add_argument("--cluster-every", type=int, default=500, help="n_psi, trama.cluster_interval_episodes (500)")
    p.add_argument("--min-samples", type=int, default=1000, help="trama.cluster_min_samples (1000)")
    p.add_argument("--max-samples", type=int, default=5000, help="M, trama.cluster_max_samples (5000)")
    p.add_argument("--vq-every-update-until", type=int, default=None,
                   help="released preset only: trama.vqvae_every_update_until_t_env (its value: 50000); "
                        "scale it with --cluster-start for small runs")
    p.add_argument("--clusterings", type=int, default=2, help="stop after this many accepted rounds; 0 = run to --t-max")
    p.add_argument("--t-max", type=int, default=None,
                   help="env-step cap (default: what --clusterings can take with episodes at their time limit)")
    p.add_argument("--batch-envs", type=int, default=8)
    p.add_argument("--test-episodes", type=int, default=8, help="greedy test episodes (one test, at t_env 0)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--episode-steps", type=int, default=90,
                   help="mean episode length for the time estimate (surcomb4 runs in results/: about 60-100)")
    p.add_argument("--assumed-rate", type=float, default=250.0,
                   help="env-steps/s for the estimate before training (TRAMA, one thread, results/: 210-320)")
    p.add_argument("--set", action="append", default=[], help="config override for every preset (after it)")
    p.add_argument("--runs-dir", type=Path, default=None, help="keep the runs here (default: a scratch folder)")
    p.add_argument("--out", type=Path, default=None, help="write clustering_quality.csv and summary.md here")
    p.add_argument("--from-runs", type=Path, nargs="+", default=None, metavar="RUN_DIR",
                   help="train nothing: report the first --clusterings rounds (0 = all) these TRAMA runs logged")
    args = p.parse_args(argv)
    args.presets = [x.strip() for x in args.presets.split(",") if x.strip()]
    unknown = [x for x in args.presets if x not in PRESETS]
    if unknown:
        p.error(f"unknown preset {unknown[0]!r}; valid: {', '.join(PRESETS)}")
    if args.clusterings < 0 or (args.clusterings == 0 and args.t_max is None and args.from_runs is None):
        p.error("--clusterings 0 needs --t-max")
    if args.t_max is None:
        args.t_max = args.cluster_start + args.clusterings * args.cluster_every * MAX_EPISODE_STEPS
    return args


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    if args.from_runs is not None:
        started = time.monotonic()
        rows = from_runs(args.from_runs, args.clusterings)
        write_outputs(args, argv, rows, (time.monotonic() - started) / 60)
        return
    torch.set_num_threads(args.threads)
    keep_freed_memory()  # as the `trama` command does
    steps = {p: expected_env_steps(args, p) for p in args.presets}
    total_min = sum(steps.values()) / args.assumed_rate / 60
    print(f"# expected env steps: {', '.join(f'{p} {s:,}' for p, s in steps.items())} "
          f"(episodes of ~{args.episode_steps} steps); about {total_min:.0f} min at {args.assumed_rate:.0f} "
          "env-steps/s (slower beside other work)", file=sys.stderr, flush=True)
    rows: list[dict[str, object]] = []
    with tempfile.TemporaryDirectory(prefix="clustering_quality_") as scratch:
        root = args.runs_dir or Path(scratch)
        started = time.monotonic()
        for preset in args.presets:
            rows += run_preset(args, preset, root)
        minutes = (time.monotonic() - started) / 60
    write_outputs(args, argv, rows, minutes)


def write_outputs(args: argparse.Namespace, argv: list[str] | None, rows: list[dict[str, object]],
                  minutes: float) -> None:
    text = to_csv(rows)
    summary = to_markdown(rows)
    print(text + "\n" + summary + f"\n# {minutes:.1f} min in all", flush=True)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        command = "python benchmarks/clustering_quality.py " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))
        atomic_write_text(args.out / "clustering_quality.csv", text)
        atomic_write_text(args.out / "summary.md", f"`{command}` ({minutes:.1f} min)\n\n" + summary)


if __name__ == "__main__":
    main()
