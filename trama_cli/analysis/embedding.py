"""`trama plot embedding`: trajectory embeddings of a `trama cluster` output in 2-D, coloured by class.

Reads a cluster output folder holding
    assignments.csv  one row per episode: `label` (cluster class) and embedding columns emb_0..emb_{d-1}
                     (other columns, e.g. task_id, pred_class, are carried into the CSV)
    codebook.csv     optional: VQ codebook vectors as emb_0..emb_{d-1}, drawn in grey
found at PATH, PATH/clusters, or the last (by name) PATH/clusters/<name>/. Embeddings with d > 2 are
projected with a PCA fitted on the episodes (scikit-learn); the codebook goes through the same PCA.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from sklearn.decomposition import PCA

from trama_cli.analysis import figures
from trama_cli.analysis.outputs import write_csv_atomic
from trama_cli.errors import UserError

ASSIGNMENTS = "assignments.csv"
CODEBOOK = "codebook.csv"


def find_cluster_output(path: Path) -> Path:
    """The cluster output folder at or under `path` (see module docstring); UserError if there is none."""
    for candidate in (path, path / "clusters"):
        if (candidate / ASSIGNMENTS).is_file():
            return candidate
    subs = sorted(p.parent for p in (path / "clusters").glob(f"*/{ASSIGNMENTS}"))
    if subs:
        return subs[-1]
    raise UserError(f"no `trama cluster` output ({ASSIGNMENTS}) under {path}; run `trama cluster {path}` first")


def _emb_columns(df: pd.DataFrame, source: Path) -> list[str]:
    cols = sorted((c for c in df.columns if c.startswith("emb_")), key=lambda c: int(c.split("_")[1]))
    if not cols:
        raise UserError(f"{source} has no embedding columns emb_0..; rerun `trama cluster`")
    return cols


def embedding_frame(folder: Path) -> pd.DataFrame:
    """Rows: kind ("episode"/"codebook"), label, pc1, pc2, plus the episodes' other assignment columns."""
    assign = pd.read_csv(folder / ASSIGNMENTS)
    if "label" not in assign.columns or assign.empty:
        raise UserError(f"{folder / ASSIGNMENTS} has no 'label' column or no rows; rerun `trama cluster`")
    cols = _emb_columns(assign, folder / ASSIGNMENTS)
    x = assign[cols].to_numpy(dtype=float)  # [N, d]
    codebook = None
    if (folder / CODEBOOK).is_file():
        cb = pd.read_csv(folder / CODEBOOK)
        codebook = cb[_emb_columns(cb, folder / CODEBOOK)].to_numpy(dtype=float)  # [C, d]
        if codebook.shape[1] != x.shape[1]:
            raise UserError(f"{folder / CODEBOOK} has {codebook.shape[1]} dims, the episodes {x.shape[1]}; rerun `trama cluster`")
    if x.shape[1] > 2:
        pca = PCA(n_components=2).fit(x)
        xy, cb_xy = pca.transform(x), (pca.transform(codebook) if codebook is not None else None)
    else:
        pad = lambda a: np.pad(a, ((0, 0), (0, 2 - a.shape[1])))  # noqa: E731 - d = 1 -> [N, 2]
        xy, cb_xy = pad(x), (pad(codebook) if codebook is not None else None)
    episodes = assign.drop(columns=cols).assign(kind="episode", pc1=xy[:, 0], pc2=xy[:, 1])
    frames = [episodes]
    if cb_xy is not None:
        frames.append(pd.DataFrame({"kind": "codebook", "label": -1, "pc1": cb_xy[:, 0], "pc2": cb_xy[:, 1]}))
    df = pd.concat(frames, ignore_index=True)
    lead = ["kind", "label", "pc1", "pc2"]
    return df[lead + [c for c in df.columns if c not in lead]]


def plot_embedding(path: Path, out_dir: Path, *, pdf: bool = False) -> list[Path]:
    folder = find_cluster_output(path)
    df = embedding_frame(folder)
    ep = df[df["kind"] == "episode"]
    cb = df[df["kind"] == "codebook"]
    fig = figures.embedding_figure(
        ep[["pc1", "pc2"]].to_numpy(), ep["label"].to_numpy(),
        codebook_xy=cb[["pc1", "pc2"]].to_numpy() if len(cb) else None,
        title=f"Trajectory embeddings ({folder.name}), PCA to 2-D, coloured by class",
    )
    csv = out_dir / "embedding.csv"
    png = figures.save(fig, out_dir, "embedding", pdf=pdf)
    write_csv_atomic(csv, df)
    return [png, csv]
