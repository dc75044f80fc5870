"""The compiled step (envs/sim/compiled_ticks.py, env.py `advance`) plays the eager step's episodes, bit for bit.

The branch-free formulation is checked on every task without compiling it (running it eagerly is quick);
compiling is checked on one task, which is where inductor could still reorder float arithmetic."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
import torch

from trama_cli.envs import make_env
from trama_cli.envs.sim import aot_graphs, compiled_ticks
from trama_cli.envs.sim import env as envmod
from trama_cli.tasks import TASKS

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


def play(env, steps: int, seed: int = 1, partial: bool = False) -> list[tuple[torch.Tensor, ...]]:
    """Random available actions for `steps` steps, resetting every env once all have ended (the training
    runner's rounds), or with `partial` each env as it ends (auto-reset, as the TorchRL wrapper does)."""
    g = torch.Generator().manual_seed(seed)
    env.reset()
    out = []
    for _ in range(steps):
        avail = env.avail_actions()
        actions = torch.multinomial(avail.float().flatten(0, 1), 1, generator=g).view(avail.shape[:2])
        result = env.step(actions)
        out.append((env.obs(), env.state(), env.avail_actions(), result.reward, result.terminated,
                    env.s.hp.clone(), env.s.pos.clone()))
        if partial and bool(result.terminated.any()):
            env.reset(result.terminated)
            out.append((env.obs(), env.state(), env.avail_actions(), env.s.types.clone(), env.s.pos.clone(),
                        env.s.max_reward.clone(), env.s.episodes.clone(), env.task_ids(), env.s.tagger.clone()))
        elif bool(result.terminated.all()):
            env.reset()
    return out


def same(a, b) -> bool:
    return len(a) == len(b) and all(torch.equal(x, y) for u, v in zip(a, b, strict=True) for x, y in zip(u, v, strict=True))


def test_the_tasks_take_every_optional_path_of_the_ticks():
    flags = {name: make_env(name, 8, 0, compiled="off")._tick_flags for name in TASKS}
    splash, bursts, heals = (any(f[i] for f in flags.values()) for i in range(3))
    assert splash and bursts and heals  # colossi, banelings and medivacs all appear in the test above


@pytest.fixture(scope="module")
def sim_cache(tmp_path_factory):
    """One cache folder for this module's builds (each costs 30-60 s), empty at its start."""
    with pytest.MonkeyPatch.context() as mp:
        folder = tmp_path_factory.mktemp("sim-graphs")
        mp.setenv(aot_graphs.CACHE_ENV, str(folder))
        mp.setattr(compiled_ticks, "_loaded", {})
        yield folder


def test_a_failed_compile_falls_back_to_the_eager_step_with_one_line(monkeypatch, capsys, tmp_path):
    def broken(*args):
        raise RuntimeError("no C++ compiler found\nmore detail")

    monkeypatch.setenv(aot_graphs.CACHE_ENV, str(tmp_path))
    monkeypatch.setattr(compiled_ticks, "_failed", None)
    monkeypatch.setattr(aot_graphs, "build", broken)
    eager = make_env("surcomb4", 4, 0, compiled="off")
    reference = play(eager, 30)
    env = make_env("surcomb4", 4, 0, compiled="step")
    assert same(play(env, 30), reference)  # the same noise reached the eager fallback: the same episodes
    assert env.compiled_mode == "off"
    lines = [line for line in capsys.readouterr().err.splitlines() if "did not build" in line]
    assert len(lines) == 1 and "no C++ compiler found" in lines[0] and "more detail" not in lines[0]
    assert not list(tmp_path.iterdir())


def test_a_build_that_fails_half_way_leaves_no_package(monkeypatch, tmp_path):
    """The package is written under another name and moved in place whole: a build that dies leaves nothing
    that a later process would load."""
    def dies(exported, package_path):
        Path(package_path).write_bytes(b"half a package")
        raise RuntimeError("killed")

    monkeypatch.setenv(aot_graphs.CACHE_ENV, str(tmp_path))
    monkeypatch.setattr(torch._inductor, "aoti_compile_and_package", dies)
    env = make_env("surcomb4", 4, 0, compiled="off")
    actions = torch.zeros(4, env.task.n_agents, dtype=torch.long)
    noise = torch.zeros(4, env.task.n_agents)
    path = aot_graphs.package_path(env, "step", (actions, noise))
    with pytest.raises(RuntimeError, match="killed"):
        aot_graphs.build(env, envmod._branch_free_step, "step", (actions, noise), path)
    assert not list(tmp_path.iterdir())


def branch_free_step_eagerly(env):
    """The compiled step's and reset's code paths, run eagerly: no compile."""
    for runner in (env._whole_step, env._whole_reset):
        runner.build = lambda env, graph, name, args: graph
    env._whole_step.want_compiled = True
    return env


@pytest.mark.parametrize("task", list(TASKS))
def test_the_branch_free_step_plays_the_eager_steps_episodes_on_every_task(task, monkeypatch):
    monkeypatch.setattr(compiled_ticks, "_failed", None)
    eager = make_env(task, 8, 3, compiled="off")
    whole = branch_free_step_eagerly(make_env(task, 8, 3, compiled="off"))
    assert same(play(eager, 120), play(whole, 120))
    assert whole._whole_step.compiled  # it took the branch-free path
    # each env reset as it ends: the reset's graph keeps the other envs' state, read-outs and enemy tags
    assert same(play(eager, 150, seed=2, partial=True), play(whole, 150, seed=2, partial=True))
    assert whole._whole_reset.compiled


def test_the_branch_free_reset_draws_only_for_the_resetting_envs(monkeypatch):
    """The compiled reset takes the eager reset's random numbers, no more: after the same resets both
    generators are at the same point."""
    monkeypatch.setattr(compiled_ticks, "_failed", None)
    eager = make_env("surcomb4", 8, 5, compiled="off")
    whole = branch_free_step_eagerly(make_env("surcomb4", 8, 5, compiled="off"))
    mask = torch.tensor([False, True, False, False, True, False, False, False])
    for env in (eager, whole):
        env.reset(mask)
        env.reset(torch.zeros(8, dtype=torch.bool))  # nobody resets: no draw at all
    assert torch.equal(eager.gen.get_state(), whole.gen.get_state())
    assert torch.equal(eager.obs(), whole.obs()) and torch.equal(eager.s.episodes, whole.s.episodes)
    assert eager.s.episodes.tolist() == [1, 2, 1, 1, 2, 1, 1, 1]


needs_compiler = pytest.mark.skipif(shutil.which("g++") is None and shutil.which("c++") is None,
                                    reason="no C++ compiler")


@needs_compiler
def test_the_compiled_step_plays_the_same_episodes_built_once_then_loaded(sim_cache, monkeypatch):
    monkeypatch.setattr(compiled_ticks, "_failed", None)
    eager = make_env("surcomb4", 4, 0, compiled="off")
    reference = play(eager, 10), play(eager, 90)
    env = make_env("surcomb4", 4, 0, compiled="step")
    builds = compiled_ticks.builds
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        first = play(env, 10)
    assert env.compiled_mode == "step" and compiled_ticks._failed is None
    assert compiled_ticks.builds == builds + 1 and len(list(sim_cache.glob("step-*.pt2"))) == 1
    # a training run's stderr stays clean: no notice from export or AOTInductor
    assert not [w for w in caught if "torch" in w.filename]
    rest = play(env, 90)
    assert same(first, reference[0]) and same(rest, reference[1])
    # another process (here: this one, its loaded graphs forgotten) loads the package and builds nothing
    monkeypatch.setattr(compiled_ticks, "_loaded", {})
    again = make_env("surcomb4", 4, 0, compiled="step")
    assert same(play(again, 10), reference[0]) and again._whole_step.compiled
    assert compiled_ticks.builds == builds + 1


@needs_compiler
def test_the_compiled_reset_plays_the_eager_resets_episodes_from_one_graph(sim_cache, monkeypatch):
    """Each env reset as it ends, compiled: one reset graph for any set of resetting envs."""
    monkeypatch.setattr(compiled_ticks, "_failed", None)
    eager = make_env("surcomb4", 4, 1, compiled="off")
    reference = play(eager, 60, partial=True), play(eager, 100, seed=3, partial=True)
    env = make_env("surcomb4", 4, 1, compiled="step")
    first = play(env, 60, partial=True)
    assert env._whole_reset.compiled and compiled_ticks._failed is None
    builds = compiled_ticks.builds
    rest = play(env, 100, seed=3, partial=True)
    assert compiled_ticks.builds == builds and len(list(sim_cache.glob("reset-*.pt2"))) == 1
    assert same(first, reference[0]) and same(rest, reference[1])


@needs_compiler
def test_auto_compiles_a_short_run_only_where_its_step_is_built(sim_cache, monkeypatch):
    """Under "auto" a run too short to repay a build compiles its step when the package is in the cache."""
    from trama_cli.config import Config
    from trama_cli.learn.loop import compile_training_step

    monkeypatch.delenv("TRAMA_SIM_COMPILE", raising=False)
    cfg = Config(task="surcomb4", batch_envs=4)
    fresh = make_env("surcomb3", 4, 0)
    assert not fresh.compiled_step_built() and not compile_training_step(fresh, cfg, 20_000)
    env = make_env("surcomb4", 4, 0, compiled="step")
    play(env, 2)  # builds (or, after the test above, loads) the step
    later = make_env("surcomb4", 4, 7)
    assert later.compiled_step_built() and compile_training_step(later, cfg, 20_000)
    assert later._whole_step.want_compiled


def test_a_packages_name_is_the_same_in_every_process_and_follows_what_it_bakes_in(tmp_path):
    """The name hashes the graph's constants (no set order, no address: two interpreters with other hash seeds
    agree), its shapes and the simulator's source."""
    code = ("import torch; from trama_cli.envs import make_env; from trama_cli.envs.sim import aot_graphs; "
            "e = make_env('surcomb4', 8, 0, compiled='step'); "
            "print(aot_graphs.package_key(e, 'step', (torch.zeros(8, 5, dtype=torch.long), torch.zeros(8, 5))))")
    keys = {subprocess.run([sys.executable, "-c", code], env={**os.environ, "PYTHONHASHSEED": seed},
                           capture_output=True, text=True, check=True).stdout.strip() for seed in ("1", "2")}
    assert len(keys) == 1
    args = (torch.zeros(8, 5, dtype=torch.long), torch.zeros(8, 5))
    key = aot_graphs.package_key(make_env("surcomb4", 8, 0, compiled="step"), "step", args)
    assert keys == {key}
    assert aot_graphs.package_key(make_env("surcomb4", 8, 3, compiled="step"), "step", args) == key  # seed: no
    assert aot_graphs.package_key(make_env("surcomb3", 8, 0, compiled="step"), "step", args) != key
    assert aot_graphs.package_key(make_env("surcomb4", 8, 0, compiled="step", ticks_per_step=4), "step", args) != key
    other_isa = "AVX2" if torch.backends.cpu.get_cpu_capability() != "AVX2" else "DEFAULT"
    with pytest.MonkeyPatch.context() as mp:  # kernels built for another vector ISA are another package
        mp.setattr(torch.backends.cpu, "get_cpu_capability", lambda: other_isa)
        assert aot_graphs.package_key(make_env("surcomb4", 8, 0, compiled="step"), "step", args) != key
    other_b = (torch.zeros(16, 5, dtype=torch.long), torch.zeros(16, 5))
    assert aot_graphs.package_key(make_env("surcomb4", 16, 0, compiled="step"), "step", other_b) != key


def test_a_packages_name_changes_with_the_simulators_source(monkeypatch, tmp_path):
    hashed = {p.name for p in aot_graphs._source_files()}
    assert {"dynamics.py", "features.py", "env.py", "spawn.py", "compiled_ticks.py", "tasks.py"} <= hashed
    source = tmp_path / "dynamics.py"
    source.write_text("a = 1\n")
    monkeypatch.setattr(aot_graphs, "_source_files", lambda: iter([source]))
    env = make_env("surcomb4", 4, 0, compiled="step")
    args = (torch.zeros(4, 5, dtype=torch.long), torch.zeros(4, 5))
    before = aot_graphs.package_key(env, "step", args)
    source.write_text("a = 2\n")
    assert aot_graphs.package_key(env, "step", args) != before


def test_the_compile_mode_comes_from_the_option_or_the_environment(monkeypatch):
    monkeypatch.setenv("TRAMA_SIM_COMPILE", "1")
    assert compiled_ticks.compile_mode() == "step" and compiled_ticks.compile_mode("off") == "off"
    monkeypatch.setenv("TRAMA_SIM_COMPILE", "0")
    assert compiled_ticks.compile_mode() == "off"
    with pytest.raises(ValueError, match="off, step, auto"):
        compiled_ticks.compile_mode("fast")


def test_unset_means_auto_which_compiles_the_training_env_only_where_it_pays(monkeypatch, tmp_path):
    """Unset, the mode is "auto": an env on its own runs eager; the training loop compiles the training env's
    step at B <= 64 on the CPU with >= 50k steps left (or with its step built already), and never elsewhere
    (nor when told 0)."""
    from trama_cli.config import Config
    from trama_cli.envs import make_env
    from trama_cli.learn.loop import compile_training_step

    monkeypatch.delenv("TRAMA_SIM_COMPILE", raising=False)
    monkeypatch.setenv(aot_graphs.CACHE_ENV, str(tmp_path))  # nothing built
    assert compiled_ticks.compile_mode() == "auto"
    pays = compiled_ticks.compiled_step_pays
    assert pays("auto", 8, "cpu", 50_000) and pays("auto", 64, "cpu", 10**6)
    assert not pays("auto", 65, "cpu", 10**6) and not pays("auto", 8, "cpu", 49_999)
    assert pays("auto", 8, "cpu", 1_000, built=True) and not pays("auto", 65, "cpu", 1_000, built=True)
    assert not pays("auto", 8, "meta", 10**6) and not pays("off", 8, "cpu", 10**6) and not pays("step", 8, "cpu", 10**6)
    env = make_env("surcomb4", 8, 0)
    assert not env._whole_step.want_compiled  # on its own: eager
    cfg = Config(task="surcomb4", batch_envs=8)
    assert not compile_training_step(env, cfg, 20_000) and not env._whole_step.want_compiled
    assert compile_training_step(env, cfg, 200_000) and env._whole_step.want_compiled
    monkeypatch.setenv("TRAMA_SIM_COMPILE", "0")
    other = make_env("surcomb4", 8, 0)
    assert not compile_training_step(other, cfg, 200_000) and not other._whole_step.want_compiled
    assert not compile_training_step(object(), cfg, 200_000)  # a backend without the switch


def test_the_compiled_step_takes_the_optional_paths_its_task_can_need_and_no_other():
    """The flags the compiled step fixes at reset come from the task's unit pool, which holds every type that
    episodes draw: colossi splash, banelings burst, medivacs heal."""
    from trama_cli.envs.sim.spawn import unit_pool
    from trama_cli.envs.sim.units import UNIT_NAMES

    flags = {}
    for name in TASKS:
        env = make_env(name, 64, 0, compiled="step")
        drawn = set()
        for _ in range(4):
            env.reset()
            drawn |= {UNIT_NAMES[i] for i in env.s.types.unique().tolist()}
        assert drawn <= unit_pool(env.task), name
        flags[name] = env._tick_flags
    assert flags["surcomb4"] == (True, False, False)  # stalkers, zealots, colossi
    assert any(f[1] for f in flags.values()) and any(f[2] for f in flags.values())
    assert any(f == (False, False, False) for f in flags.values())


@pytest.mark.parametrize("task", list(TASKS))
def test_the_compiled_steps_observation_by_blocks_equals_the_in_place_one(task, monkeypatch):
    """While compiling, observe concatenates the observation's blocks (`_obs_by_cat`) instead of writing them
    into slices; run eagerly both ways on states mid-episode (deaths, tags, medivac slots), the same floats."""
    from dataclasses import fields

    from trama_cli.envs.sim import features
    from trama_cli.envs.sim.dynamics import agent_offsets
    from trama_cli.envs.sim.state import SimState

    env = make_env(task, 8, 4, compiled="off")
    play(env, 25)
    noise = torch.rand(8, env.task.n_agents, generator=torch.Generator().manual_seed(0))

    def observe(compiling: bool) -> tuple[torch.Tensor, ...]:
        monkeypatch.setattr(features.torch.compiler, "is_compiling", lambda: compiling)
        s = SimState(**{f.name: getattr(env.s, f.name).clone() for f in fields(env.s)})
        off = agent_offsets(s.pos, env.task.n_agents)
        out = features.observe(s, env.st, env.layout, env.facts, env.sight, env.shoot, env.grid, noise, off)
        return (*out, s.tagger)

    by_blocks, in_place = observe(True), observe(False)
    assert all(torch.equal(x, y) for x, y in zip(by_blocks, in_place, strict=True))
    assert by_blocks[0].abs().sum() > 0


def test_the_cache_keeps_the_most_recently_used_packages(tmp_path):
    for i in range(6):
        package = tmp_path / f"step-{i}.pt2"
        package.write_bytes(b"x")
        os.utime(package, (1_000_000 + i, 1_000_000 + i))
    os.utime(tmp_path / "step-0.pt2")  # loaded just now
    (tmp_path / "notes.txt").write_text("not a package")
    aot_graphs.prune(tmp_path, keep=3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt", "step-0.pt2", "step-4.pt2", "step-5.pt2"]
