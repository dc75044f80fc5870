"""Does f_psi need standardised inputs? `trama.classifier_inputs` standardised (ours) against raw (released code).

For each TRAMA run folder given, the embeddings are those its latest checkpoint would cluster: the code
sequences of every episode in its replay buffer, embedded with its codebook as its config says (sum or mean).
Their labels are K-means's at the run's n_cl. f_psi is then fitted on 80% of them with the run's own classifier
schedule, once with each input mode and for several classifier seeds, and scored on the held-out 20%:
accuracy (agreement with K-means) and the last pass's training loss. This is the classifier's whole job in
TRAMA, labelling episodes the last clustering has not seen.

    .venv/bin/python benchmarks/classifier_inputs.py ~/trama-runs/surcomb4_1M/surcomb4/trama/* \
        --out results/clustering_quality/classifier_inputs

Writes (with --out) classifier_inputs.csv and summary.md, atomically.
"""

from __future__ import annotations

import argparse
import io
import sys
import time
from pathlib import Path

import pandas as pd
import torch
import yaml
from report_files import write_report

from trama_cli.methods.trama import CODES_FIELD
from trama_cli.runs import BUFFER_FILE, RunFolder
from trama_cli.trama.classifier import ClassifierTrainer
from trama_cli.trama.embedding import trajectory_embedding

MODES = ("standardised", "raw")


def run_embeddings(path: Path) -> tuple[torch.Tensor, dict, int]:
    """Embeddings [N, d] of every stored episode of the run's latest checkpoint, its config (trama.n_cl: the
    checkpoint's) and the checkpoint's t_env."""
    cfg = yaml.safe_load((path / "config.yaml").read_text())
    if cfg.get("method") != "trama":
        raise SystemExit(f"classifier_inputs.py: {path} is a {cfg.get('method')} run; pass TRAMA runs")
    folder, state = RunFolder.open(path).load_state("latest")
    if not (folder / BUFFER_FILE).is_file():
        raise SystemExit(f"classifier_inputs.py: {folder} holds no replay buffer (only the latest checkpoint does)")
    buffer = torch.load(folder / BUFFER_FILE, map_location="cpu", weights_only=True, mmap=True)
    size = int(buffer["size"])
    codes = buffer["tensors"]["field." + CODES_FIELD][:size].long()
    codebook = state["method_state"]["vqvae"]["codebook"].float()
    # The clusterer's n_cl, not config.yaml's: with trama.adaptive_n_cl the config holds only the first.
    cfg["trama"]["n_cl"] = int(state["method_state"]["clusterer"]["n_cl"])
    return trajectory_embedding(codes, codebook, cfg["trama"]["embedding"]), cfg, int(folder.name)


def kmeans_labels(embeddings: torch.Tensor, n_cl: int, seed: int) -> torch.Tensor:
    from sklearn.cluster import KMeans

    km = KMeans(n_clusters=n_cl, n_init=10, random_state=seed).fit(embeddings.double().numpy())
    return torch.as_tensor(km.labels_, dtype=torch.long)


def compare(embeddings: torch.Tensor, labels: torch.Tensor, n_cl: int, trama_cfg: dict, *, seeds: int,
            split_seed: int = 0) -> list[dict[str, object]]:
    """One row per (mode, classifier seed): held-out accuracy, last training loss, fit seconds."""
    order = torch.randperm(len(labels), generator=torch.Generator().manual_seed(split_seed))
    cut = int(0.8 * len(order))
    train, test = order[:cut], order[cut:]
    rows = []
    for mode in MODES:
        for seed in range(seeds):
            trainer = ClassifierTrainer(
                embeddings.shape[1], lr=trama_cfg.get("classifier_lr", 1e-3),
                epochs=trama_cfg.get("classifier_epochs"), batch_size=trama_cfg.get("classifier_batch_size", 32),
                standardise=mode == "standardised", seed=seed,
            )
            started = time.perf_counter()
            loss = trainer.fit(embeddings[train], labels[train], n_cl)
            seconds = time.perf_counter() - started
            accuracy = float((trainer.predict(embeddings[test]) == labels[test]).float().mean())
            rows.append({"inputs": mode, "seed": seed, "accuracy": accuracy, "train_loss": loss, "fit_s": seconds})
    return rows


def summarise(frame: pd.DataFrame) -> str:
    table = frame.groupby(["run", "t_env", "embedding", "n", "inputs"], sort=False).agg(
        accuracy=("accuracy", "mean"), accuracy_min=("accuracy", "min"), train_loss=("train_loss", "mean"),
        fit_s=("fit_s", "mean")).reset_index()
    lines = ["| run | checkpoint t_env | embedding | episodes | f_psi inputs | held-out accuracy (mean, min) "
             "| last training loss | fit s |", "|---|---:|---|---:|---|:-:|:-:|---:|"]
    for r in table.itertuples():
        lines.append(f"| {r.run} | {r.t_env:,} | {r.embedding} | {r.n} | {r.inputs} | {r.accuracy:.3f} ({r.accuracy_min:.3f}) "
                     f"| {r.train_loss:.3f} | {r.fit_s:.1f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", type=Path, help="TRAMA run folders (their latest checkpoint holds the buffer)")
    p.add_argument("--seeds", type=int, default=3, help="classifier seeds per input mode (default 3)")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    started = time.monotonic()
    rows = []
    for path in args.runs:
        embeddings, cfg, t_env = run_embeddings(path)
        n_cl = int(cfg["trama"]["n_cl"])
        labels = kmeans_labels(embeddings, n_cl, seed=0)
        for row in compare(embeddings, labels, n_cl, cfg["trama"], seeds=args.seeds):
            rows.append({"run": path.name, "t_env": t_env, "embedding": cfg["trama"]["embedding"], "n": len(labels), **row})
    frame = pd.DataFrame(rows)
    buf = io.StringIO()
    frame.to_csv(buf, index=False, float_format="%.6g")
    summary = summarise(frame)
    minutes = (time.monotonic() - started) / 60
    print(buf.getvalue() + "\n" + summary + f"\n# {minutes:.1f} min in all", flush=True)
    if args.out is not None:
        write_report(args.out, "classifier_inputs.py", argv or sys.argv[1:], {"classifier_inputs.csv": buf.getvalue()},
                     summary, note=f" ({minutes:.1f} min)")


if __name__ == "__main__":
    main()
