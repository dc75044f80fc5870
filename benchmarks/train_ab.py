"""Whole-training A/B: the same `trama train` at a reference commit and at this tree, alternated, one thread each.

    .venv/bin/python benchmarks/train_ab.py REF [--pairs 3] [--t-max 30000] [--methods qplex,trama]

REF is any commit (a tag, a hash, HEAD~5): it is checked out as a detached git worktree in a temporary folder
and run from there with this venv's packages (PYTHONPATH puts its trama_cli first), so only trama's own code
differs. Each method runs `trama train surcomb4 --method M --t-max T --threads 1` (TRAMA clustering from 10k
steps every 200 episodes, so its clustering and classifier are in the measured time; see EXTRA), REF and HEAD alternately, `--pairs` times;
every process is timed whole (start-up and the GRU kernel build included, as a user waits for them). Interleaving
spreads a busy neighbour evenly over both sides. First, untimed, each side runs once with TRAMA_SIM_COMPILE=1
for 2,000 steps (`--no-warm-up` skips it): that builds what a side compiles (this tree's simulator graphs in
their cache, aot_graphs.py; a reference's inductor cache), as a machine that has trained before has it. Prints CSV rows and, per method, the median of the per-pair
ratios REF time / HEAD time (above 1: HEAD is faster).
Prints CSV: benchmark,case,metric,value,unit
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# TRAMA clusters from 10k steps on 200 stored sequences, every 200 episodes: three clusterings in a 30k run
# (~650 episodes), so K-means, f_psi's training and pi_zeta's cross-entropy are in the measured time. The
# defaults (1,000 sequences, every 500 episodes) would never cluster within 30k steps.
EXTRA = {"trama": ["--set", "trama.cluster_start_t_env=10000", "--set", "trama.cluster_min_samples=200",
                   "--set", "trama.cluster_interval_episodes=200"]}


def train_command(method: str, t_max: int, runs: Path, name: str) -> list[str]:
    return [sys.executable, "-m", "trama_cli.cli.app", "train", "surcomb4", "--method", method, "--t-max", str(t_max),
            "--threads", "1", "--runs-dir", str(runs), "--name", name, *EXTRA.get(method, [])]


def timed(cmd: list[str], tree: Path, **extra_env: str) -> float:
    env = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1", **extra_env}
    start = time.perf_counter()
    subprocess.run(cmd, cwd=tree, env=env, check=True, capture_output=True, text=True)
    return time.perf_counter() - start


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("ref", help="the reference commit")
    parser.add_argument("--pairs", type=int, default=3)
    parser.add_argument("--t-max", type=int, default=30_000)
    parser.add_argument("--methods", default="qplex,trama")
    parser.add_argument("--dry-run", action="store_true", help="print the commands and stop")
    parser.add_argument("--no-warm-up", action="store_true", help="skip the untimed compiling run of each side")
    args = parser.parse_args()
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    resolved = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--verify", f"{args.ref}^{{commit}}"],
                              capture_output=True, text=True)
    if resolved.returncode != 0:
        print(f"train_ab.py: {args.ref!r} is not a commit of this repository", file=sys.stderr)
        return 2
    ref = resolved.stdout.strip()
    head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    if args.dry_run:
        if not args.no_warm_up:
            print("TRAMA_SIM_COMPILE=1 " + " ".join(train_command(methods[0], 2_000, Path("WARM"), "warm")))
        for m in methods:
            print(" ".join(train_command(m, args.t_max, Path("RUNS"), "ab")))
        return 0
    print("benchmark,case,metric,value,unit")
    with tempfile.TemporaryDirectory() as tmp:
        worktree = Path(tmp) / "ref"
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(worktree), ref], check=True,
                       capture_output=True)
        try:
            if not args.no_warm_up:
                for side, tree in (("ref", worktree), ("head", REPO)):
                    runs = Path(tmp) / f"warm_{side}"
                    wall = timed(train_command(methods[0], 2_000, runs, "warm"), tree, TRAMA_SIM_COMPILE="1")
                    shutil.rmtree(runs, ignore_errors=True)
                    print(f"train_ab,warm-up {side} (untimed in the ratios),wall_s,{wall:.1f},s", flush=True)
            for method in methods:
                ratios = []
                for i in range(args.pairs):
                    times = {}
                    for side, tree in (("ref", worktree), ("head", REPO)):  # alternated within each pair
                        runs = Path(tmp) / f"runs_{side}"
                        times[side] = timed(train_command(method, args.t_max, runs, f"{method}_{i}"), tree)
                        shutil.rmtree(runs, ignore_errors=True)
                        print(f"train_ab,{method} {side} pair {i},wall_s,{times[side]:.1f},s", flush=True)
                    ratios.append(times["ref"] / times["head"])
                print(f"train_ab,{method} {ref[:7]} vs {head[:7]},median_speedup,{statistics.median(ratios):.2f},x",
                      flush=True)
        finally:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(worktree)], capture_output=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
