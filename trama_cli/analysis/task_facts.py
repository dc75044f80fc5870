"""The few task facts analysis needs, read from the task registry (`trama_cli.tasks`), imported lazily."""

from __future__ import annotations

from trama_cli.errors import UserError


def _task(task_name: str):  # noqa: ANN202 - trama_cli.tasks.Task, imported lazily
    try:
        from trama_cli.tasks import get_task
    except ImportError:
        raise UserError("the task registry (trama_cli.tasks) is not available; pass --max-return") from None
    return get_task(task_name)


def reward_mode_of(task_name: str) -> tuple[str, int]:
    """(reward mode, number of enemies) of a task."""
    task = _task(task_name)
    return str(task.reward_mode), int(task.n_enemies)


def enemy_team_hp_shield(task_name: str) -> list[float]:
    """Σ(health_max + shield_max) of each enemy team the task can draw at reset (from the sim's unit table)."""
    from trama_cli.envs.sim.units import TYPE_ID, unit_table
    from trama_cli.tasks import Combinations, FixedTeams

    task = _task(task_name)
    table = unit_table("cpu")
    hp_shield = {name: float(table.hp[i] + table.shield[i]) for name, i in TYPE_ID.items()}
    if isinstance(task.teams, FixedTeams):
        teams = [tuple(u for u, _, _ in task.teams.enemies)]
    elif isinstance(task.teams, Combinations):
        teams = list(task.teams.combos)  # the enemy team copies the drawn ally combination
    else:
        teams = task.compositions()  # SMACv2 random teams: every composition the draw can make
    return [sum(hp_shield[u] for u in team) for team in teams]


def default_n_cl(task_name: str) -> int | None:
    """The paper's default n_cl for a task (None if the registry is unavailable)."""
    try:
        return int(_task(task_name).n_cl)
    except UserError:
        return None
