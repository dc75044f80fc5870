"""Placeholder: filled in by the issue that owns these commands."""

from trama_cli.cli.common import App


def register(app: App) -> None:
    """Add this group's commands to the app."""
