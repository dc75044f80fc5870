"""One agent step's game ticks as one compiled function (inductor's CPU code), bit for bit the ticks of
dynamics.py, and the runner that compiles the whole step.

At small B the eager ticks cost little arithmetic and many op dispatches (eight ticks of ~55 small ops each);
compiled, a step's ticks are one call. The compiled function must trace without a graph break, so it is
branch-free where `dynamics.tick` branches on tensor values: every tick fires, heals and rebuilds the alive-only
quantities (adding zeros and recomputing equal values where the eager tick skips them), and splash damage is
dense over (attacker, victim) instead of over the firing attackers, accumulated attacker by attacker in the
eager path's order, so every float sum is the same. Which optional paths exist (splash, baneling bursts,
medivac heals) is static per reset and chosen by Python flags; each combination, B and unit count is a graph of
its own.

`StepRunner` runs the whole step (env.py `advance`, which calls these dense ticks) as one compiled graph when
asked (TRAMA_SIM_COMPILE=1, or `make_env(..., compiled="step")`) and it builds, else (no C++ compiler, an
inductor error) eagerly, with one warning line. The same switch compiles the reset of the envs that just ended
(env.py `renew`, after its random draws: spawn.py `spawn_draws`), one graph over all B envs for any of them.
The graphs are built ahead of time, once per machine and code version, and loaded from disk after that
(aot_graphs.py).
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch

from trama_cli.envs.sim import aot_graphs
from trama_cli.envs.sim import units as U
from trama_cli.envs.sim.dynamics import Live, Pairs, Plan, apply_damage, tick, walk
from trama_cli.envs.sim.state import SimState
from trama_cli.envs.sim.units import UnitTable

COMPILE_ENV = "TRAMA_SIM_COMPILE"


def _splash(s: SimState, st: UnitTable, fire: torch.Tensor, n_agents: int, raw: torch.Tensor,
            hits: torch.Tensor, bursts: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """dynamics._splash over every (attacker, victim) pair, [B, U, U]; non-firing attackers add exact zeros."""
    u = s.hp.shape[1]
    t = s.order_target
    x, y = s.pos[..., 0], s.pos[..., 1]
    cx, cy = x.gather(1, t), y.gather(1, t)  # each attacker's target
    sx, sy = cx - x, cy - y
    length = torch.hypot(sx, sy).clamp(min=1e-6)
    px, py = (-sy / length)[:, :, None], (sx / length)[:, :, None]
    rx, ry = x[:, None, :] - cx[:, :, None], y[:, None, :] - cy[:, :, None]
    along = (rx * px + ry * py).clamp(-U.COLOSSUS_LINE_HALF_LENGTH, U.COLOSSUS_LINE_HALF_LENGTH)
    radius = st.radius[:, None, :]
    hit = torch.hypot(rx - along * px, ry - along * py) <= radius + U.COLOSSUS_LINE_HALF_WIDTH
    if bursts:
        in_burst = torch.hypot(x[:, None, :] - x[:, :, None], y[:, None, :] - y[:, :, None]) <= radius + U.BANELING_BURST_RADIUS
        hit = torch.where((st.splash == 2)[:, :, None], in_burst, hit)
    is_enemy = torch.arange(u, device=t.device) >= n_agents
    # xor, not !=: inductor's value-range analysis fails on != between bools (torch 2.13)
    victims = (is_enemy[None, None, :] ^ is_enemy[None, :, None]) & (s.alive & ~st.air)[:, None, :]
    target = torch.nn.functional.one_hot(t, u).to(raw.dtype)  # the target itself is always hit
    n = st.hits[:, :, None] * torch.maximum(hit.to(raw.dtype) * victims.to(raw.dtype), target)
    per_hit = st.damage[:, :, None] + st.bonus_light[:, :, None] * st.light[:, None, :]
    firing = fire[:, :, None]
    dealt = torch.where(firing, per_hit * n, 0.0)
    counted = torch.where(firing, n, 0.0)
    for a in range(u):  # attacker by attacker, the order in which the eager path's index_put_ accumulates
        raw = raw + dealt[:, a]
        hits = hits + counted[:, a]
    return raw, hits


def dense_tick(s: SimState, st: UnitTable, p: Plan, pairs: Pairs, grid: torch.Tensor | None, dt: float,
               n_agents: int, splash: bool, bursts: bool, heals: bool) -> None:
    """dynamics.tick without value-dependent branches (see the module docstring); advances `s` in place."""
    k = p.k
    live = Live.build(s, p, pairs)
    goal = torch.where(p.is_move, s.order_point, s.pos.gather(1, p.tgt2))
    to_goal = goal - s.pos
    d_goal = torch.hypot(to_goal[..., 0], to_goal[..., 1])
    in_reach = d_goal <= p.reach
    fire = live.armed & in_reach & (s.cooldown <= k.zero)
    fire_f = fire.float()
    raw = torch.zeros_like(s.hp).scatter_add_(1, p.tgt, p.damage * fire_f)
    hits = torch.zeros_like(s.hp).scatter_add_(1, p.tgt, p.hits * fire_f)
    if splash:
        splashing = fire & p.splash
        raw, hits = _splash(s, st, splashing, n_agents, raw, hits, bursts)
        if bursts:
            s.hp = s.hp * (~(splashing & (st.splash == 2))).float()  # a baneling dies in its own burst
    apply_damage(s, st, raw, hits, k)
    s.cooldown = s.cooldown + fire_f * st.cooldown
    if heals:
        healing = (live.active > 0) & p.heal_ok & in_reach
        missing = (st.hp - s.hp).gather(1, p.tgt)
        amount = torch.minimum(torch.minimum(missing, s.energy * U.HP_PER_ENERGY),
                               torch.full_like(missing, U.HEAL_PER_LOOP * dt)) * healing.float()
        s.hp = torch.minimum(s.hp.scatter_add(1, p.tgt, amount), st.hp) * (s.hp > 0).float()
        s.energy = s.energy - amount / U.HP_PER_ENERGY

    s.pos = walk(s, p, live, pairs, grid, to_goal, d_goal)
    s.cooldown = (s.cooldown - k.dt).clamp(min=k.zero)
    s.since_damage = s.since_damage + k.dt
    s.alive = s.hp > k.zero


def dense_ticks(s: SimState, st: UnitTable, p: Plan, pairs: Pairs, grid: torch.Tensor | None, dt: float,
                n_agents: int, n_ticks: int, splash: bool, bursts: bool, heals: bool) -> None:
    for _ in range(n_ticks):
        dense_tick(s, st, p, pairs, grid, dt, n_agents, splash, bursts, heals)


def eager_ticks(s: SimState, st: UnitTable, p: Plan, pairs: Pairs, grid: torch.Tensor | None, dt: float,
                n_agents: int, n_ticks: int) -> None:
    """dynamics.tick n_ticks times: the eager step's ticks."""
    live = None
    for _ in range(n_ticks):  # a loop over ticks, never over envs or units
        live = tick(s, st, p, pairs, grid, dt, n_agents, live)


COMPILE_MODES = ("off", "step", "auto")
# "auto": where the compiled step repays itself. It runs 2-4x the eager step at B=8, 1.2-1.9x at 64, slower at
# 512 (README, "Measured"). Building its package costs 30-60 s once per machine and code version (aot_graphs.py),
# loading a built one ~0.05 s. So: the training env at B <= 64 on the CPU, in a run with >= 50k steps left (where
# a build repays itself) or whose package is already built; never the test env (a few dozen steps per round).
AUTO_MAX_BATCH = 64
AUTO_MIN_STEPS = 50_000


def compile_mode(setting: str | None = None) -> str:
    """Whether the simulator compiles its step: "off", "step" or "auto" (the default: the training loop
    compiles the training env's step where it pays, `compiled_step_pays`; an env on its own runs eager).
    `setting` None reads TRAMA_SIM_COMPILE: unset or auto, 0 off, 1 or step on."""
    raw = os.environ.get(COMPILE_ENV, "") if setting is None else setting
    value = raw.strip().lower()
    mode = {"": "auto", "0": "off", "false": "off", "no": "off", "1": "step", "true": "step", "on": "step",
            "yes": "step"}.get(value, value)
    if mode not in COMPILE_MODES:
        raise ValueError(f"the simulator's compile mode must be one of {', '.join(COMPILE_MODES)} (or "
                         f"{COMPILE_ENV}=0/1), got {raw!r}")
    return mode


def compiled_step_pays(mode: str, batch: int, device: torch.device | str, remaining_steps: int,
                       built: bool = False) -> bool:
    """Whether the training loop should compile its training env's step under `mode` (see AUTO_*); `built`:
    the step's package is already in the cache."""
    return (mode == "auto" and torch.device(device).type == "cpu" and batch <= AUTO_MAX_BATCH
            and (built or remaining_steps >= AUTO_MIN_STEPS))


_failed: str | None = None  # why compiling failed in this process (then every env runs eager)
_loaded: dict[Path, aot_graphs.Loaded] = {}  # the packages this process has loaded, by path
compile_seconds = 0.0  # time this process spent building or loading compiled graphs
builds = 0  # packages this process built (the others came from the cache)


def _package(env: object, graph: Callable[..., tuple | None], name: str, args: tuple) -> aot_graphs.Loaded:
    """The built graph for this env's task, B and flags: from this process, else the disk cache, else built."""
    global compile_seconds, builds
    start = time.perf_counter()
    path = aot_graphs.package_path(env, name, args)
    if path not in _loaded:
        if not path.exists():
            aot_graphs.build(env, graph, name, args, path)
            builds += 1
        _loaded[path] = aot_graphs.Loaded(path, aot_graphs.held_slots(env))
    compile_seconds += time.perf_counter() - start
    return _loaded[path]


class StepRunner:
    """Runs one whole-batch function of the simulator (env.py: `advance`, one agent step, or `renew`, a reset)
    as one compiled graph (aot_graphs.py), else eagerly; `compiled` says which ran last. `graph` is what gets
    compiled, `eager` what runs without a compiler; both take the same arguments, the random numbers already
    drawn, so a failed build changes no episode."""

    def __init__(self, graph: Callable[..., tuple | None], want_compiled: bool, eager: Callable[..., tuple | None] | None = None,
                 name: str = "step") -> None:
        self.graph = graph
        self.eager = graph if eager is None else eager
        self.want_compiled = want_compiled
        self.name = name
        self.compiled = False
        self.build = _package  # (env, graph, name, args) -> the compiled graph (tests run the graph itself)
        self._fn: Callable[..., tuple | None] | None = None
        self._shape: tuple | None = None  # what the graph in _fn was built for

    def __call__(self, env: object, *args: object) -> tuple | None:
        global _failed
        if _failed is None:
            # what a graph bakes in that can change in one env's life (its flags switch to the task pool's at
            # the first reset after `use_compiled_step`): a change loads the graph built for the new one
            shape = (env.s.pos.shape, env.ticks_per_step, env._tick_flags, env.has_shields, env.has_slow_regen,
                     env.has_healers)
            try:
                if self._fn is None or shape != self._shape:
                    self._fn, self._shape = self.build(env, self.graph, self.name, args), shape
                out = self._fn(env, *args)
            except Exception as err:  # noqa: BLE001 - no compiler, an inductor bug: fall back, say why once
                _failed = f"{type(err).__name__}: {str(err).strip().splitlines()[0] if str(err).strip() else ''}"
                print(f"trama: the simulator's compiled {self.name} did not build ({_failed[:200]}); running the "
                      f"simulator eagerly (same results, slower; unset {COMPILE_ENV} to skip the attempt)",
                      file=sys.stderr)
            else:
                self.compiled = True
                return out
        self.compiled = False
        return self.eager(env, *args)
