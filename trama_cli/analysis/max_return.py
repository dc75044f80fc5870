"""The maximum attainable test return of a task, the default normaliser of the cumulative return.

SMACv2 divides every step reward by max_reward / reward_scale_rate, with
    max_reward = n_enemies * reward_death_value + reward_win + Σ enemy (health_max + shield_max)
where the sum is taken over the enemy team of the env's *first* reset and then kept fixed
(spec/smacv2_and_simulator.md §1.6). So the best return of one episode depends on the reward mode:

- "dense" (stock SMACv2): a perfect win earns exactly max_reward before scaling, i.e. reward_scale_rate
  (20) after it. (An episode against a heavier team than the first one can earn slightly more; 20 is
  the SMAC convention and what this module returns.)
- "kills_only" (TRAMA's multi-tasks: +10 per kill, +200 on a win, -5 per ally death, no damage term):
  a perfect win earns n_enemies*10 + 200 before scaling. The scale is smallest, and the return
  largest, when the first reset drew the team with the least HP+shield, so the maximum is
  (10E + 200) * 20 / (10E + 200 + min over teams Σ(hp + shield)), e.g. 250*20/1030 ≈ 4.85 for 3s2z.
- "sparse": a win gives +1 before scaling, so 20 / (10E + 200 + min Σ(hp + shield)).

Taking the least-HP team makes the normalised value an upper bound (<= 1) whatever the draws were.
"""

from __future__ import annotations

from collections.abc import Sequence

from trama_cli.errors import UserError

REWARD_DEATH_VALUE = 10.0
REWARD_WIN = 200.0
REWARD_SCALE_RATE = 20.0
REWARD_MODES = ("dense", "kills_only", "sparse")


def max_test_return(
    reward_mode: str,
    n_enemies: int,
    team_hp_shield: Sequence[float],
    *,
    reward_death_value: float = REWARD_DEATH_VALUE,
    reward_win: float = REWARD_WIN,
    reward_scale_rate: float = REWARD_SCALE_RATE,
) -> float:
    """Best return of one episode under SMACv2 scaling; team_hp_shield = Σ(hp+shield) of each possible enemy team."""
    if reward_mode == "dense":
        return reward_scale_rate
    if reward_mode not in REWARD_MODES:
        raise UserError(f"unknown reward mode {reward_mode!r}; expected one of {', '.join(REWARD_MODES)}")
    if not team_hp_shield:
        raise UserError(f"the {reward_mode} maximum return needs the enemy teams' HP+shield; pass --max-return")
    base = n_enemies * reward_death_value + reward_win
    scale = (base + min(team_hp_shield)) / reward_scale_rate
    win_reward = base if reward_mode == "kills_only" else 1.0
    return win_reward / scale


def task_max_return(task_name: str) -> float:
    """max_test_return for a registered task, from its reward mode and enemy unit statistics."""
    from trama_cli.analysis.task_facts import enemy_team_hp_shield, reward_mode_of

    mode, n_enemies = reward_mode_of(task_name)
    teams = enemy_team_hp_shield(task_name) if mode != "dense" else []
    return max_test_return(mode, n_enemies, teams)
