"""`trama cluster`: embed and cluster greedy episodes of a TRAMA run (logic in trama/cluster_report.py)."""

from __future__ import annotations

from pathlib import Path

import typer

from trama_cli.cli.common import App


def register(app: App) -> None:
    """Add `cluster`."""

    @app.command("cluster")
    def cluster_cmd(
        run_dir: Path = typer.Argument(..., help="A run folder made by `trama train ... --method trama`."),
        checkpoint: str = typer.Option("latest", "--checkpoint", help="latest, best or a t_env step."),
        episodes: int = typer.Option(64, "--episodes", help="Greedy episodes to embed and cluster."),
        n_cl: int = typer.Option(None, "--n-cl", help="Number of classes (default: the run's current n_cl)."),
        seed: int = typer.Option(0, "--seed", help="Seed of the episodes and of K-means."),
    ) -> None:
        """Writes RUN_DIR/clusters/<name>/: assignments.csv, centroids.csv, summary.json, embedding.png."""
        from trama_cli.trama.cluster_report import check_request, cluster_run, write_report

        check_request(run_dir, episodes, n_cl)  # bad input fails before any episode runs or file is written
        report, name = cluster_run(run_dir, checkpoint=checkpoint, episodes=episodes, n_cl=n_cl, seed=seed)
        out = write_report(run_dir, report, name)
        s = report.summary
        fmt = lambda v: "n/a" if v is None else f"{v:.3f}"  # noqa: E731
        typer.echo(
            f"{s['episodes']} episodes, n_cl {s['n_cl']} ({s['init']}): silhouette {fmt(s['silhouette'])}, "
            f"ARI {fmt(s['ari'])}, NMI {fmt(s['nmi'])} vs true tasks -> {out}"
        )
