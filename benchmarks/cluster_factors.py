"""What do a TRAMA run's trajectory classes follow? Unit combination, episode length or return.

For each run folder given, the episodes of its latest checkpoint's replay buffer carry the labels its last
clustering gave them. This scores those labels (and a fresh K-means on the current embeddings) against
three partitions: the true unit combination, the quartile of episode length and the quartile of episode
return. It reports ARI and NMI for each partition, plus per class the number of episodes, their mean
length and return, and the share of the class's most common unit combination.

    .venv/bin/python benchmarks/cluster_factors.py ~/trama-runs/surcomb4_1M/surcomb4/trama/* \
        --out results/clustering_quality/cluster_factors
"""

from __future__ import annotations

import argparse
import io
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from classifier_inputs import kmeans_labels, run_embeddings
from report_files import write_report
from sklearn.metrics import adjusted_rand_score, normalized_mutual_info_score

from trama_cli.methods.trama import LABEL_FIELD
from trama_cli.runs import BUFFER_FILE, RunFolder


def quartiles(values: np.ndarray) -> np.ndarray:
    return np.digitize(values, np.quantile(values, [0.25, 0.5, 0.75]))


def run_factors(path: Path) -> tuple[list[dict[str, object]], list[dict[str, object]]]:
    """(one row per labelling x partition: ARI, NMI; one row per stored class: size, length, return, purity)."""
    embeddings, cfg, t_env = run_embeddings(path)
    folder, _ = RunFolder.open(path).load_state("latest")
    tensors = torch.load(folder / BUFFER_FILE, map_location="cpu", weights_only=True, mmap=True)["tensors"]
    n = embeddings.shape[0]
    units = tensors["task_ids"][:n].long().numpy()
    length = tensors["lengths"][:n].long().numpy()
    episode_return = tensors["reward"][:n].float().sum(1).numpy()
    stored = tensors["field." + LABEL_FIELD][:n].long().numpy()
    n_cl = int(cfg["trama"]["n_cl"])
    partitions = {"unit combination": units, "length quartile": quartiles(length), "return quartile": quartiles(episode_return)}
    scores = []
    for labelling, labels in (("last clustering", stored), ("K-means now", kmeans_labels(embeddings, n_cl, 0).numpy())):
        ok = labels >= 0
        for name, truth in partitions.items():
            scores.append({"run": path.name, "t_env": t_env, "labels": labelling, "against": name,
                           "ari": adjusted_rand_score(truth[ok], labels[ok]),
                           "nmi": normalized_mutual_info_score(truth[ok], labels[ok])})
    classes = []
    for k in np.unique(stored[stored >= 0]).tolist():  # labels of an earlier, larger n_cl (adaptive) too
        members = stored == k
        if members.any():
            classes.append({"run": path.name, "class_id": k, "episodes": int(members.sum()),
                            "mean_length": float(length[members].mean()),
                            "mean_return": float(episode_return[members].mean()),
                            "top_combination_share": float(np.bincount(units[members]).max() / members.sum())})
    return scores, classes


def markdown(scores: pd.DataFrame, classes: pd.DataFrame) -> str:
    wide = scores.pivot_table(index=["run", "labels"], columns="against", values="ari", sort=False)
    lines = ["ARI of the classes against each partition (NMI in the CSV):", "",
             "| run | labels | " + " | ".join(wide.columns) + " |", "|---|---|" + ":-:|" * len(wide.columns)]
    for (run, labels), row in wide.iterrows():
        lines.append(f"| {run} | {labels} | " + " | ".join(f"{v:.2f}" for v in row) + " |")
    lines += ["", "The last clustering's classes:", "",
              "| run | class | episodes | mean length | mean return | top combination share |", "|---|---|--:|--:|--:|--:|"]
    for r in classes.itertuples():
        lines.append(f"| {r.run} | {r.class_id} | {r.episodes} | {r.mean_length:.0f} | {r.mean_return:.2f} | "
                     f"{r.top_combination_share:.2f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", type=Path, help="TRAMA run folders (their latest checkpoint holds the buffer)")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    scores, classes = [], []
    for path in args.runs:
        s, c = run_factors(path)
        scores += s
        classes += c
    scores_df, classes_df = pd.DataFrame(scores), pd.DataFrame(classes)
    summary = markdown(scores_df, classes_df)
    buf = io.StringIO()
    scores_df.to_csv(buf, index=False, float_format="%.4g")
    print(buf.getvalue() + "\n" + summary, flush=True)
    if args.out is not None:
        files = {"cluster_factors.csv": buf.getvalue(), "classes.csv": classes_df.to_csv(index=False, float_format="%.4g")}
        write_report(args.out, "cluster_factors.py", argv or sys.argv[1:], files, summary)


if __name__ == "__main__":
    main()
