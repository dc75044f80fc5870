"""Rebuild ood_eval/ from its committed episode rows (ood_episodes.csv), as `trama table ood` would from the run
folders, which were not committed. Every run here trained on surcomb4, so that is the one in-distribution task.

Usage: python results/surcomb4_100000/rebuild_ood_eval.py   (with trama_cli importable)
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from trama_cli.analysis.ood_report import task_order, write_ood_report

HERE = Path(__file__).resolve().parent
ID_TASKS = {"surcomb4"}


def main() -> None:
    out = HERE / "ood_eval"
    episodes = pd.read_csv(out / "ood_episodes.csv")
    labels = list(dict.fromkeys(episodes["label"].astype(str)))
    tasks = task_order(episodes, ID_TASKS, None)
    for path in write_ood_report(episodes, out, tasks=tasks, labels=labels, id_tasks=ID_TASKS):
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
