"""What `trama cluster` computes and writes: greedy episodes of a TRAMA run, embedded and clustered.

Under RUN_DIR/clusters/<name>/ (written to a temporary folder, then renamed, so a failure leaves nothing):
assignments.csv, centroids.csv, latents.csv, codebook.csv, summary.json and embedding.png, as trama_cli/schema.py
documents them. embedding.png is drawn by `trama plot embedding`'s plotter (analysis/embedding.py) from the
files beside it, so the command can redraw it later.
K-means starts from the run's own last centroids when --n-cl is the run's n_cl (so class k means what it
meant in training and can be compared with the agents' predictions); otherwise k-means++ (n_init 10).
"""

from __future__ import annotations

import copy
import json
import math
import os
import shutil
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
from sklearn.exceptions import ConvergenceWarning

from trama_cli import schema
from trama_cli.errors import UserError, warn
from trama_cli.learn.build import EnvFactory, derive_seed
from trama_cli.learn.evaluate import MAX_ENVS_PER_ROUND, load_policy
from trama_cli.learn.runner import run_episodes
from trama_cli.methods.trama import CLASS_FIELD, TramaMethod, majority_class, state_mask
from trama_cli.runs import RunFolder, atomic_write_text
from trama_cli.trama.clustering import TrajectoryClusterer

ASSIGNMENT_COLUMNS = schema.CLUSTER_ASSIGNMENT_COLUMNS


@dataclass
class ClusterReport:
    assignments: pd.DataFrame  # ASSIGNMENT_COLUMNS, one row per episode
    centroids: np.ndarray  # [n_cl, d]
    summary: dict[str, Any]
    latents: np.ndarray  # [P, d] encoder outputs x of every valid state of every episode
    latent_t: np.ndarray  # [P] timestep of each latent
    latent_episode: np.ndarray  # [P] episode index of each latent
    codebook: np.ndarray  # [C, d]


def report_name(checkpoint_dir: Path, episodes: int, n_cl: int, seed: int) -> str:
    return f"{checkpoint_dir.name}_ep{episodes}_k{n_cl}_seed{seed}"


def check_request(run_dir: Path, episodes: int, n_cl: int | None) -> RunFolder:
    """Validate before any work: a TRAMA run folder, enough episodes for the classes."""
    run = RunFolder.open(Path(run_dir))
    cfg = run.load_config()
    if cfg.method != "trama":
        raise UserError(f"{run_dir} is a {cfg.method!r} run; `trama cluster` needs a run trained with --method trama")
    if n_cl is not None and n_cl < 2:
        raise UserError(f"--n-cl must be >= 2 (got {n_cl})")
    k = n_cl if n_cl is not None else 2
    if episodes <= k:
        raise UserError(f"--episodes ({episodes}) must exceed the number of classes ({k}); e.g. --episodes 64")
    return run


def cluster_run(
    run_dir: Path,
    *,
    checkpoint: str = "latest",
    episodes: int = 64,
    n_cl: int | None = None,
    seed: int = 0,
    env_factory: EnvFactory | None = None,
    backend: str | None = None,
    device: str = "auto",
) -> tuple[ClusterReport, str]:
    """Run `episodes` greedy episodes with the run's model (on `device`), embed and cluster them (K-means on
    the host); returns (report, name).

    backend names what env_factory plays on, for the summary (default: the run's)."""
    run = check_request(run_dir, episodes, n_cl)
    policy = load_policy(run.path, run.load_config().task, min(episodes, MAX_ENVS_PER_ROUND), seed, checkpoint,
                         env_factory, device=device)
    cfg, path, env, agent, method = policy.cfg, policy.checkpoint_dir, policy.env, policy.agent, policy.method
    assert isinstance(method, TramaMethod)
    k = n_cl if n_cl is not None else method.n_cl
    if episodes <= k:
        raise UserError(f"--episodes ({episodes}) must exceed the number of classes ({k}); e.g. --episodes 64")

    generator = torch.Generator().manual_seed(derive_seed(seed, "explore"))
    rows: list[dict[str, Any]] = []
    codes_list, lat, lat_t, lat_ep = [], [], [], []
    labels_txt = list(env.task_labels)
    while len(rows) < episodes:
        batch, stats = run_episodes(
            env, agent, method, epsilon=0.0, test=True, generator=generator,
            timeout_is_terminal=cfg.learner.timeout_is_terminal,
        )
        take = min(batch.batch_size, episodes - len(rows))
        codes = method.encode(batch)[:take]  # [b, T+1]
        mask = state_mask(batch)[:take].cpu()  # the latents go to numpy
        with torch.no_grad():
            x = method.vqvae.encoder(batch.state[:take].to(method.device)).cpu()  # [b, T+1, d]
        steps = torch.arange(mask.shape[1])[None].expand_as(mask)
        first = len(rows)
        lat.append(x[mask].numpy())
        lat_t.append(steps[mask].numpy())
        lat_ep.append((torch.arange(take)[:, None].expand_as(mask) + first)[mask].numpy())
        majority, share = majority_class(batch.fields[CLASS_FIELD][:take, : batch.max_t], batch.filled[:take], method.k_max)
        classifier = method.label_with_classifier(codes)
        for i in range(take):
            tid = int(stats.task_ids[i])
            rows.append({
                "episode": first + i, "task_id": tid,
                "task_label": labels_txt[tid] if 0 <= tid < len(labels_txt) else str(tid),
                "classifier_label": int(classifier[i]), "pred_majority_class": int(majority[i]),
                "pred_confidence": float(share[i]), "length": int(stats.lengths[i]),
                "return": float(stats.returns[i]), "won": int(stats.won[i]),
            })
        # Sequences of different rounds differ in length; pad to a common T+1 with PAD_CODE.
        codes_list.append(codes)
    width = max(c.shape[1] for c in codes_list)
    all_codes = torch.cat([torch.nn.functional.pad(c, (0, width - c.shape[1]), value=-1) for c in codes_list])
    emb = method.embed(all_codes)  # [N, d]

    clusterer, init = _clusterer(method, k, seed)
    task_ids = torch.tensor([r["task_id"] for r in rows])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)  # said below, in one line of ours
        result = clusterer.fit(emb, task_ids=task_ids)
    found = len(result.labels.unique())
    if found < result.n_cl:
        warn(f"the {episodes} episodes fall into only {found} of the {result.n_cl} classes (too few distinct "
             "embeddings); more --episodes or a later checkpoint may separate them")
    frame = pd.DataFrame(rows)
    frame["label"] = result.labels.numpy()
    frame = frame[ASSIGNMENT_COLUMNS]
    agree = float((frame["label"] == frame["pred_majority_class"]).mean())
    summary = {
        "silhouette": _finite(result.silhouette),
        "ari": result.ari,
        "nmi": result.nmi,
        "n_cl": result.n_cl,
        "init": init,
        "episodes": episodes,
        "seed": seed,
        "checkpoint": path.name,
        "task": cfg.task,
        "backend": backend or cfg.env.backend,
        "embedding": cfg.trama.embedding,
        "prediction_agreement": agree,  # share of episodes whose agents' majority class is the K-means class
        "classifier_agreement": float((frame["label"] == frame["classifier_label"]).mean()),
    }
    report = ClusterReport(
        assignments=frame, centroids=result.centroids.numpy(), summary=summary,
        latents=np.concatenate(lat), latent_t=np.concatenate(lat_t), latent_episode=np.concatenate(lat_ep),
        codebook=method.vqvae.codebook.detach().numpy(),
    )
    return report, report_name(path, episodes, result.n_cl, seed)


def _clusterer(method: TramaMethod, k: int, seed: int) -> tuple[TrajectoryClusterer, str]:
    trained = method.clusterer
    if trained.centroids is not None and trained.n_cl == k:
        c = copy.deepcopy(trained)
        c.adaptive, c.carry_over = False, True  # one run from the trained centroids: labels keep their meaning
        return c, "trained_centroids"
    return TrajectoryClusterer(k, seed=seed, carry_over=False, n_init_first=10), "kmeans++"


def _finite(v: float) -> float | None:
    return None if v is None or math.isnan(v) else float(v)


def write_report(run_dir: Path, report: ClusterReport, name: str) -> Path:
    """Write the report to RUN_DIR/clusters/<name>/ atomically (replacing an older one); returns the folder."""
    root = Path(run_dir) / "clusters"
    root.mkdir(exist_ok=True)
    final, tmp, old = root / name, root / f".{name}.tmp", root / f".{name}.old"
    for p in (tmp, old):
        if p.exists():
            shutil.rmtree(p)
    tmp.mkdir()
    atomic_write_text(tmp / schema.CLUSTER_ASSIGNMENTS, report.assignments.to_csv(index=False))
    d = report.centroids.shape[1]
    cents = pd.DataFrame(report.centroids, columns=[f"c{i}" for i in range(d)])
    cents.insert(0, "class", range(len(cents)))
    atomic_write_text(tmp / schema.CLUSTER_CENTROIDS, cents.to_csv(index=False))
    xs = schema.latent_columns(report.latents.shape[1])
    latents = pd.DataFrame(report.latents, columns=xs)
    latents.insert(0, "t", report.latent_t)
    latents.insert(0, "episode", report.latent_episode)
    atomic_write_text(tmp / schema.CLUSTER_LATENTS, latents.to_csv(index=False))
    codebook = pd.DataFrame(report.codebook, columns=xs)
    codebook.insert(0, "code", range(len(codebook)))
    atomic_write_text(tmp / schema.CLUSTER_CODEBOOK, codebook.to_csv(index=False))
    atomic_write_text(tmp / schema.CLUSTER_SUMMARY, json.dumps(report.summary, indent=2) + "\n")
    from trama_cli.analysis.embedding import write_cluster_figure  # matplotlib loads only here

    write_cluster_figure(tmp, tmp / schema.CLUSTER_FIGURE)
    if final.exists():
        os.replace(final, old)
    os.replace(tmp, final)
    if old.exists():
        shutil.rmtree(old)
    return final

