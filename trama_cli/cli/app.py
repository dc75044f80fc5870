"""The `trama` console script: one Typer app, one module per command group."""

from __future__ import annotations

import typer

from trama_cli import __version__
from trama_cli.allocator import keep_freed_memory
from trama_cli.cli import cluster, envs, export, ood, plot, sweep, train
from trama_cli.cli.common import App

app = App(
    name="trama",
    help="TRAMA experiment suite: train, evaluate, cluster, ood-eval and plot on a batched SMACv2-compatible simulator.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


def _print_version(value: bool) -> None:
    if value:
        typer.echo(f"trama {__version__}")
        raise typer.Exit()


@app.callback()
def _options(
    version: bool = typer.Option(False, "--version", callback=_print_version, is_eager=True,
                                 help="Print the version and exit."),
) -> None:
    # Options of `trama` itself; the app's help text above stays the group's description.
    return None


for group in (envs, train, sweep, cluster, ood, plot, export):
    group.register(app)


def main() -> None:
    keep_freed_memory()  # learner updates reuse freed blocks instead of faulting in fresh pages (allocator.py)
    app()


if __name__ == "__main__":
    main()
