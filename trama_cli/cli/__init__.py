"""Typer command-line interface: parses, validates, calls the core; no logic lives here."""
