"""SimEnv: B SMACv2-style episodes stepped in one call (backend "sim"; protocol in envs/api.py)."""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, fields

import torch

from trama_cli.envs.api import StepResult
from trama_cli.envs.sim import aot_graphs, rewards
from trama_cli.envs.sim.compiled_ticks import (
    StepRunner,
    compile_mode,
    dense_ticks,
    eager_ticks,
)
from trama_cli.envs.sim.dynamics import (
    Pairs,
    agent_offsets,
    plan,
    regenerate_shields,
    regenerate_slow,
    terrain_grid,
)
from trama_cli.envs.sim.enemy_ai import enemy_orders
from trama_cli.envs.sim.features import make_layout, observe, ranges, unit_facts
from trama_cli.envs.sim.spawn import (
    Spawn,
    SpawnDraws,
    draw_spawn,
    full_health,
    spawn_constants,
    spawn_draws,
    spawn_from_draws,
    unit_pool,
)
from trama_cli.envs.sim.state import MOVE, NO_ORDER, TARGET, SimState, unit_stats
from trama_cli.envs.sim.units import TYPE_ID, UNIT_NAMES, UNITS, unit_table
from trama_cli.tasks import FixedTeams, Task
from trama_cli.unit_types import RACE

GATES = ("smacv2_bug", "per_row", "none")
LOOPS_PER_STEP = 8
MOVE_AMOUNT = 2.0
_MOVE_VECTORS = ((0.0, 0.0), (0.0, 0.0), (0.0, 1.0), (0.0, -1.0), (1.0, 0.0), (-1.0, 0.0))  # by action index


class InvalidActionError(ValueError):
    """An action outside the availability mask was stepped while validate_actions is on."""


@dataclass(frozen=True)
class Unit:
    """One unit of an explicit layout (SimEnv.from_units). None means the type's maximum (energy: 50)."""

    type: str
    team: int  # 0 ally (agent), 1 enemy
    x: float
    y: float
    health: float | None = None
    shield: float | None = None
    cooldown: float = 0.0  # game loops until the weapon is ready
    energy: float | None = None


class SimEnv:
    """The embedded simulator. All state is [B, U, ...] tensors on `device`; one generator per batch.

    `self.s` (SimState) is advanced in place by `step` (cheaper than a new record per tick); the
    tensors returned by obs()/state()/avail_actions()/step() are fresh each step and never mutated.
    Extra read-outs for policies and analysis: `s` (positions, health, orders), `st` (the unit table
    gathered per unit), `shoot`/`sight` ([B, U] mask and sight ranges).
    """

    def __init__(self, task: Task, n_envs: int, seed: int, device: str | torch.device = "cpu", *,
                 validate_actions: bool = False, enemy_obs_gate: str | None = None, ticks_per_step: int = 8,
                 fixed_spawn: Spawn | None = None, compiled: str | None = None) -> None:
        gate = task.enemy_obs_gate if enemy_obs_gate is None else enemy_obs_gate
        if gate not in GATES:
            raise ValueError(f"enemy_obs_gate must be one of {', '.join(GATES)}, got {gate!r}")
        if not 1 <= ticks_per_step <= 64:
            raise ValueError(f"ticks_per_step must be in 1..64, got {ticks_per_step}")
        self.task = task
        self.n_envs = n_envs
        self.device = torch.device(device)
        self.validate_actions = validate_actions
        self.ticks_per_step = ticks_per_step
        # compiled_ticks.py: the step, and the reset's work after its random draws, each as one compiled graph
        self._whole_step = StepRunner(_branch_free_step, compile_mode(compiled) == "step", eager=_eager_step)
        self._whole_reset = StepRunner(renew, True, name="reset")
        self.gen = torch.Generator(device=self.device).manual_seed(seed)
        self.table = unit_table(self.device)
        self.layout = make_layout(task, gate, self.device)
        self.grid = terrain_grid(task.terrain, self.device)
        self.fixed_spawn = fixed_spawn
        # every unit type an episode can hold: which optional paths the compiled step must be able to take
        self.unit_pool = unit_pool(task) if fixed_spawn is None else frozenset(
            UNIT_NAMES[i] for i in fixed_spawn.types.unique().tolist())
        splash = {UNITS[u].splash for u in self.unit_pool}
        # shields, slow regeneration, healers, and the ticks' (splash, bursts, heals): fixed for the env's life
        self._pool_paths = (any(UNITS[u].shield > 0 for u in self.unit_pool),
                            any(RACE[u] == "zerg" or u == "medivac" for u in self.unit_pool),
                            "medivac" in self.unit_pool,
                            (bool(splash - {0}), 2 in splash, "medivac" in self.unit_pool))
        self.task_labels: list[str] = task.task_labels
        self.attack_point = torch.tensor(task.enemy_attack_point, device=self.device)
        self.move_vectors = torch.tensor(_MOVE_VECTORS, device=self.device) * MOVE_AMOUNT
        self.pairs = Pairs.build(task.n_agents + task.n_enemies, self.device)
        self.env_info = _env_info(task)
        self._spawn_consts = spawn_constants(task, self.device)
        self.s = self._blank(n_envs)
        self._reset_eager(None)  # the first reset always eagerly: it creates the read-out caches

    @classmethod
    def from_units(cls, task: Task, units: Sequence[Unit] | Sequence[Sequence[Unit]], seed: int = 0,
                   device: str | torch.device = "cpu", **options: object) -> SimEnv:
        """An env whose every episode starts from explicit units (one list per env, or one list for B=1).

        Allies become agents in the order given; enemies keep their order. Obs layout, reward and
        rules come from `task`; the team sizes from the lists (all lists must agree).
        """
        envs = [list(units)] if units and isinstance(units[0], Unit) else [list(x) for x in units]  # type: ignore[arg-type]
        per_env = [[u for u in env if u.team == 0] + [u for u in env if u.team == 1] for env in envs]
        n_allies = {sum(u.team == 0 for u in env) for env in per_env}
        n_units = {len(env) for env in per_env}
        if len(n_allies) != 1 or len(n_units) != 1:
            raise ValueError("every env of from_units needs the same number of allies and of enemies")
        a = n_allies.pop()
        first = per_env[0]
        fixed = FixedTeams(tuple((u.type, u.x, u.y) for u in first[:a]), tuple((u.type, u.x, u.y) for u in first[a:]))
        task = dataclasses.replace(task, n_agents=a, n_enemies=len(first) - a, teams=fixed, starts=None)
        dev = torch.device(device)
        table = unit_table(dev)
        types = torch.tensor([[TYPE_ID[u.type] for u in env] for env in per_env], device=dev)
        pos = torch.tensor([[[u.x, u.y] for u in env] for env in per_env], device=dev)
        spawn = full_health(types, pos, torch.zeros(len(per_env), dtype=torch.long, device=dev), table)
        for name in ("health", "shield", "energy"):
            given = torch.tensor([[float("nan") if getattr(u, name) is None else getattr(u, name) for u in env]
                                  for env in per_env], device=dev)
            key = "hp" if name == "health" else name
            setattr(spawn, key, torch.where(given.isnan(), getattr(spawn, key), given))
        spawn.cooldown = torch.tensor([[u.cooldown for u in env] for env in per_env], device=dev)
        return cls(task, len(per_env), seed, dev, fixed_spawn=spawn, **options)  # type: ignore[arg-type]

    # ------------------------------------------------------------------ protocol
    def reset(self, mask: torch.Tensor | None = None) -> None:
        """New episodes in every env, or where mask [B] is True (the others keep theirs)."""
        # Compiled: the resets of envs as they end (auto-reset wrappers, benchmarks), where a reset comes every
        # few steps. A reset of every env (the training runner's rounds) comes once per round: eager.
        if self._whole_step.want_compiled and self.fixed_spawn is None and mask is not None:
            self._reset_compiled(mask)
        else:
            self._reset_eager(mask)

    def _reset_eager(self, mask: torch.Tensor | None) -> None:
        rows = torch.arange(self.n_envs, device=self.device) if mask is None else mask.nonzero().squeeze(1)
        if rows.numel() == 0:
            return
        spawn = self._spawn(rows)
        fresh = self._fresh(spawn, rows)
        self.s.assign(rows, fresh)
        self._derive(self._whole_step.want_compiled)
        keep = None if mask is None else ~mask
        self._refresh(keep, tag_twice=True)

    def _reset_compiled(self, mask: torch.Tensor) -> None:
        """The eager reset's episodes from one compiled graph over all B envs (`renew`): the random numbers are
        drawn first, from the same generator in the same order, for the resetting envs only."""
        rows = mask.nonzero().squeeze(1)
        if rows.numel() == 0:
            return
        draws = spawn_draws(self.task, rows.numel(), self.gen).padded(rows, self.n_envs)
        a = self.task.n_agents
        # reset's two observations each draw an enemy-tag visit order over all B envs (features.observe)
        noise = (tuple(torch.rand(self.n_envs, a, generator=self.gen, device=self.device) for _ in range(2))
                 if self.layout.gate != "none" else self.gen)
        self._whole_reset(self, mask.bool(), draws, noise)

    def _derive(self, pool_paths: bool) -> None:
        """What follows from the units' types after a reset: their stats, pairs, ranges and read-out facts, and
        which optional paths a step takes. pool_paths (the compiled step): those of the task's unit pool."""
        self.st = unit_stats(self.table, self.s.types)
        self.pairs.set_units(self.st)
        self.sight, self.shoot = ranges(self.task, self.st)
        if pool_paths:
            self._take_pool_paths(self)
            return
        self.has_shields = bool((self.st.shield > 0).any())
        self.has_slow_regen = bool((self.st.zerg | self.st.healer).any())
        self.has_healers = bool(self.st.healer[:, self.task.n_agents:].any())
        # which of the ticks' optional paths these units can take (compiled_ticks.py): splash, bursts, heals
        self._tick_flags = (bool((self.st.splash > 0).any()), bool((self.st.splash == 2).any()),
                            bool(self.st.healer.any()))
        self.facts = unit_facts(self.layout, self.st, self.s.types)

    def _take_pool_paths(self, env: SimEnv) -> None:
        """Set on `env` (this env or a copy of it) the optional paths of the task's unit pool. Which paths a step
        takes must not change from reset to reset, or every new mix of units would need a new compiled step:
        take each path some unit of the pool needs. A path with none of its units present changes nothing (the
        tests hold the episodes equal to the eager ones), and one that no unit of the pool needs is never taken
        eagerly either."""
        env.has_shields, env.has_slow_regen, env.has_healers, env._tick_flags = self._pool_paths
        env.facts = unit_facts(self.layout, self.st, self.s.types, ally_healers="medivac" in self.task.type_bit_order)

    def compiled_step_built(self) -> bool:
        """Whether the compiled step this env will run (after its next reset, with the pool's paths) is built in
        the cache already (aot_graphs.py), so compiling it costs a load, not a build."""
        probe = copy.copy(self)
        self._take_pool_paths(probe)
        a = self.task.n_agents
        actions = torch.zeros(self.n_envs, a, dtype=torch.long, device=self.device)
        noise = torch.zeros(self.n_envs, a, device=self.device) if self.layout.gate != "none" else self.gen
        return aot_graphs.package_path(probe, "step", (actions, noise)).exists()

    def step(self, actions: torch.Tensor) -> StepResult:
        a = self.task.n_agents
        if actions.shape != (self.n_envs, a):
            raise ValueError(f"actions must have shape [{self.n_envs}, {a}], got {list(actions.shape)}")
        actions = actions.to(self.device, torch.long)
        if self.validate_actions:
            self._check(actions, ~self.s.terminated)
        if self._whole_step.want_compiled:
            # The step's one random draw (the enemy-tag visit order), taken here from the same generator at the
            # same point of its sequence, so the compiled graph needs no generator.
            noise = (torch.rand(self.n_envs, a, generator=self.gen, device=self.device)
                     if self.layout.gate != "none" else self.gen)
            reward, terminated, info = self._whole_step(self, actions, noise)
        else:
            reward, terminated, info = advance(self, actions, self.gen, False)
        return StepResult(reward=reward, terminated=terminated, info=info)

    def use_compiled_step(self) -> None:
        """Compile the step from the next reset on (the training loop's "auto" choice, compiled_ticks.py); the
        episodes are the eager ones bit for bit, so switching changes no result."""
        self._whole_step.want_compiled = True

    @property
    def compiled_mode(self) -> str:
        """Whether the last step ran compiled (envs/sim/compiled_ticks.py): "step", or "off" (eager)."""
        return "step" if self._whole_step.compiled else "off"

    def obs(self) -> torch.Tensor:
        return self._obs

    def state(self) -> torch.Tensor:
        return self._state

    def avail_actions(self) -> torch.Tensor:
        return self._avail

    def task_ids(self) -> torch.Tensor:
        return self.s.task_id.clone()  # a copy: the state rows are overwritten in place at reset

    def resume_state(self) -> dict[str, torch.Tensor]:
        """What future episodes depend on: the generator, and each env's episode count and the reward
        scale SMACv2 fixes at an env's first reset (learn.checkpoint.SupportsResume)."""
        return {"generator": self.gen.get_state(), "episodes": self.s.episodes.clone(),
                "max_reward": self.s.max_reward.clone(), "device_type": self.device.type}

    def load_resume_state(self, state: dict[str, torch.Tensor]) -> None:
        """Restore `resume_state()`; the episodes in progress are not restored (runners reset first).
        ValueError when it was saved on another kind of device: CPU and CUDA generator states differ."""
        saved_on = state.get("device_type", "cpu")
        if saved_on != self.device.type:
            raise ValueError(f"the simulator's state was saved on {saved_on}, this simulator runs on {self.device.type}")
        self.gen.set_state(state["generator"])
        self.s.episodes.copy_(state["episodes"])
        self.s.max_reward.copy_(state["max_reward"])

    # ------------------------------------------------------------------ internals
    def _spawn(self, rows: torch.Tensor) -> Spawn:
        if self.fixed_spawn is None:
            return draw_spawn(self.task, rows.numel(), self.gen, self.table)
        f = self.fixed_spawn
        return Spawn(**{k.name: getattr(f, k.name)[rows] for k in fields(f)})

    def _blank(self, n: int) -> SimState:
        a, e = self.task.n_agents, self.task.n_enemies
        u, dev = a + e, self.device
        zf = torch.zeros(n, u, device=dev)
        zl = torch.zeros(n, u, dtype=torch.long, device=dev)
        zb = torch.zeros(n, dtype=torch.bool, device=dev)
        return SimState(types=zl.clone(), pos=torch.zeros(n, u, 2, device=dev), hp=zf.clone(), shield=zf.clone(),
                        energy=zf.clone(), cooldown=zf.clone(), since_damage=zf.clone(), order=zl.clone(),
                        order_point=torch.zeros(n, u, 2, device=dev), order_target=zl.clone(),
                        alive=zf.bool(), dead_counted=zf.bool(), steps=zb.long(), terminated=zb.clone(),
                        battle_won=zb.clone(), timed_out=zb.clone(), max_reward=torch.ones(n, device=dev),
                        episodes=zb.long(), task_id=zb.long(),
                        last_action=torch.full((n, a), -1, dtype=torch.long, device=dev),
                        tagger=torch.full((n, e), -1, dtype=torch.long, device=dev))

    def _fresh(self, spawn: Spawn, rows: torch.Tensor | None) -> SimState:
        """New episodes' state from `spawn`, for the envs at rows [N] (None: every env, in order)."""
        episodes = self.s.episodes if rows is None else self.s.episodes[rows]
        max_reward = self.s.max_reward if rows is None else self.s.max_reward[rows]
        fresh = self._blank(spawn.types.shape[0])
        for name in ("types", "pos", "hp", "shield", "energy", "cooldown", "task_id"):
            setattr(fresh, name, getattr(spawn, name))
        fresh.alive = spawn.hp > 0
        fresh.dead_counted = ~fresh.alive
        fresh.order_point = spawn.pos.clone()
        first = episodes == 0  # SMACv2 fixes max_reward at each env's first reset
        fresh.max_reward = torch.where(first, rewards.max_reward(self.table, spawn.types, self.task.n_agents),
                                       max_reward)
        fresh.episodes = episodes + 1
        return fresh

    def _refresh(self, keep: torch.Tensor | None, tag_twice: bool,
                 gen: torch.Generator | torch.Tensor | tuple[torch.Tensor, torch.Tensor] | None = None) -> None:
        """Recompute obs/state/avail once; rows where keep [B] is True keep their cache and tags."""
        old_tagger = self.s.tagger.clone()
        a = self.task.n_agents
        off = agent_offsets(self.s.pos, a)
        self._d_ae = off[:, :, a:, 0]  # reused by the enemy trigger at the next step (positions are unchanged)
        obs, state, avail = observe(self.s, self.st, self.layout, self.facts, self.sight, self.shoot, self.grid,
                                    self.gen if gen is None else gen, off, tag_twice)
        if keep is None or not hasattr(self, "_obs"):
            self._obs, self._state, self._avail = obs, state, avail
            return
        self._obs = torch.where(keep[:, None, None], self._obs, obs)
        self._state = torch.where(keep[:, None], self._state, state)
        self._avail = torch.where(keep[:, None, None], self._avail, avail)
        self.s.tagger = torch.where(keep[:, None], old_tagger, self.s.tagger)

    def _check(self, actions: torch.Tensor, running: torch.Tensor) -> None:
        n = self.task.n_actions
        in_range = (actions >= 0) & (actions < n)
        ok = in_range & self._avail.gather(2, actions.clamp(0, n - 1)[..., None]).squeeze(-1)
        bad = ~ok & running[:, None]
        if bool(bad.any()):
            b, ag = (int(i) for i in bad.nonzero()[0])
            allowed = self._avail[b, ag].nonzero().squeeze(1).tolist()
            raise InvalidActionError(f"env {b}, agent {ag}: action {int(actions[b, ag])} is not available "
                                     f"(available: {allowed}); pick actions from avail_actions()")

    def _orders(self, actions: torch.Tensor) -> None:
        """Agents' actions -> persistent SC2-style orders (no-op keeps the current order)."""
        s, a = self.s, self.task.n_agents
        act = actions.clamp(min=0)
        live = s.alive[:, :a] & ~s.terminated[:, None]
        order, tgt, point = s.order[:, :a], s.order_target[:, :a], s.order_point[:, :a]
        is_move = live & (act >= 2) & (act <= 5)
        is_target = live & (act >= 6)
        is_stop = live & (act == 1)
        j = (act - 6).clamp(min=0)
        target_unit = torch.where(self.st.healer[:, :a], j, j + a)  # a medivac's slot j is ally j
        order = torch.where(is_move, MOVE, torch.where(is_target, TARGET, torch.where(is_stop, NO_ORDER, order)))
        tgt = torch.where(is_target, target_unit.clamp(max=s.types.shape[1] - 1), tgt)
        step = self.move_vectors[act.clamp(max=5)]
        point = torch.where(is_move[..., None], s.pos[:, :a] + step, point)
        s.order = torch.cat([order, s.order[:, a:]], 1)
        s.order_target = torch.cat([tgt, s.order_target[:, a:]], 1)
        s.order_point = torch.cat([point, s.order_point[:, a:]], 1)



def advance(env: SimEnv, actions: torch.Tensor, gen: torch.Generator | torch.Tensor,
            branch_free: bool) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
    """One agent step of every env, in place: (reward [B], terminated [B], info). branch_free: no branch on
    tensor values, for the compiled step (compiled_ticks.py): the ticks are its dense ticks, the finished envs
    are always restored (a no-op where all run) and `gen` is the visit-order noise, drawn beforehand."""
    s, a = env.s, env.task.n_agents
    running = ~s.terminated
    all_running = False if branch_free else bool(running.all())
    frozen = None if all_running else SimState(**{f.name: getattr(s, f.name).clone() for f in fields(s)})
    s.last_action = torch.where(running[:, None], actions, s.last_action)
    env._orders(actions)
    enemy_orders(s, env.st, env._d_ae, a, env.task.enemy_ai, env.attack_point, env.has_healers)
    prev_total = s.hp + s.shield
    dt = LOOPS_PER_STEP / env.ticks_per_step
    p = plan(s, env.st, dt, flags=not branch_free)
    observed_pos = s.pos  # the ticks replace s.pos, never write into it
    if branch_free:
        dense_ticks(s, env.st, p, env.pairs, env.grid, dt, a, env.ticks_per_step, *env._tick_flags)
    else:
        eager_ticks(s, env.st, p, env.pairs, env.grid, dt, a, env.ticks_per_step)
    # SMACv2 keeps a dead unit's last observed record, taken at the start of the step in which
    # it died; the obs_enemies gate measures distances to the body from there (spec 1.4.4).
    s.pos = torch.where(s.alive[..., None], s.pos, observed_pos)
    if env.has_shields:
        regenerate_shields(s, env.st, LOOPS_PER_STEP)
    if env.has_slow_regen:
        regenerate_slow(s, env.st, LOOPS_PER_STEP)
    # Orders end when a MOVE point is reached or a TARGET has died.
    reached = (s.order == MOVE) & ((s.order_point - s.pos).abs().amax(-1) < 1e-4)
    gone = (s.order == TARGET) & ~s.alive.gather(1, s.order_target)
    s.order = torch.where(reached | gone | ~s.alive, NO_ORDER, s.order)
    s.steps = s.steps + 1
    lost, won, draw = rewards.game_end(env.task, s, env.st)
    reward = rewards.step_reward(env.task, s, prev_total, lost, won)
    timeout = (s.steps >= env.task.episode_limit) & ~(lost | won | draw)
    s.terminated = lost | won | draw | timeout
    s.battle_won = won
    s.timed_out = timeout
    # SMACv2 bookkeeping: dead enemies lose their tag; so do enemies tagged by a dead agent.
    tagger_dead = ~s.alive[:, :a].gather(1, s.tagger.clamp(min=0))
    s.tagger = torch.where(~s.alive[:, a:] | tagger_dead, -1, s.tagger)
    if frozen is not None:
        s.keep_where(running, frozen)
    env._refresh(None if frozen is None else ~running, tag_twice=False, gen=gen)
    reward = torch.where(running, reward, 0.0)
    info = {"battle_won": s.battle_won.clone(), "dead_allies": (~s.alive[:, :a]).sum(1),
            "dead_enemies": (~s.alive[:, a:]).sum(1), "episode_limit": s.timed_out.clone()}
    return reward, s.terminated.clone(), info

def _branch_free_step(env: SimEnv, actions: torch.Tensor, noise: torch.Tensor | torch.Generator) -> tuple:
    """`advance` as the compiled step runs it (one graph, no value-dependent branch)."""
    return advance(env, actions, noise, True)


def _eager_step(env: SimEnv, actions: torch.Tensor, noise: torch.Tensor | torch.Generator) -> tuple:
    """`advance` as the compiled step's eager fallback runs it, on the same visit-order noise."""
    return advance(env, actions, noise, False)


def renew(env: SimEnv, resetting: torch.Tensor, draws: SpawnDraws,
          noise: tuple[torch.Tensor, torch.Tensor] | torch.Generator) -> None:
    """The compiled reset (compiled_ticks.py): new episodes where resetting [B] is True, from `draws` (padded to
    B rows, `SpawnDraws.padded`) and reset's two enemy-tag visit orders `noise`, drawn beforehand. Branch-free
    and over every env, so one graph serves every reset: the other envs' spawn is computed and discarded, and
    their state and read-outs are kept by `where`; the numbers are the eager reset's."""
    env.s.keep_where(~resetting, env._fresh(spawn_from_draws(env.task, draws, env.table, env._spawn_consts), None))
    env._derive(pool_paths=True)
    env._refresh(~resetting, tag_twice=True, gen=noise)


def _env_info(task: Task) -> dict[str, object]:
    bits = [f"type_{i}" for i in range(task.unit_type_bits)]
    shield_a = ["shield"] if task.ally_shield_bits else []
    shield_e = ["shield"] if task.enemy_shield_bits else []
    return {
        "obs_shape": task.obs_shape, "state_shape": task.state_shape, "n_actions": task.n_actions,
        "n_agents": task.n_agents, "n_enemies": task.n_enemies, "episode_limit": task.episode_limit,
        "agent_features": ["health", "energy/cooldown", "rel_x", "rel_y", *shield_a, *bits],
        "enemy_features": ["health", "rel_x", "rel_y", *shield_e, *bits],
        "cap_shape": task.unit_type_bits, "unit_dim": task.unit_dim,
    }


__all__ = ["SimEnv", "Unit", "InvalidActionError"]
