"""The training loop, top to bottom: test (on schedule) -> collect B episodes -> store -> method hook ->
B learner updates -> log -> checkpoint. It is the only place that knows the schedule.

The schedule: every cadence of a run, and the `Counters` field that remembers its last time (all in the
checkpoint). "episode" counts collected episodes; it steps by one before each of a round's B updates.
- test run: before a round, at t_env 0, then once t_env - last_test_t >= test.interval_steps; and at the end.
- training round: B episodes collected, stored; `Method.on_episodes_stored` on them.
- clustering (methods with "cluster" in `Method.scheduled`, TRAMA): after a round is stored, once
  t_env >= trama.cluster_start_t_env and the buffer holds trama.cluster_min_samples episodes: at every round
  until one is accepted (`ever_clustered`), then every trama.cluster_interval_episodes episodes or every
  trama.cluster_interval_t_env steps, whichever first (`last_cluster_episode`, `last_cluster_t_env`; both
  reset even by a rejected clustering) -> `Method.cluster`.
- learner update: learner.updates_per_episode (1, the paper's ratio) per collected episode once the buffer holds learner.batch_size_episodes:
  `Method.before_update` -> `QLearner.update` -> VQ-VAE step when due -> `Method.after_update` -> targets.
- VQ-VAE step (methods with "vqvae" in `Method.scheduled`, TRAMA): every trama.vqvae_update_interval_episodes
  episodes (`last_vq_step_episode`), and at every update while t_env <= trama.vqvae_every_update_until_t_env
  -> `Method.vqvae_step`.
- target networks: every learner.target_update_interval_episodes episodes (`last_target_copy_episode`),
  after the update: `QLearner.update_targets` copies the agent's and mixer's targets and every pair
  `Method.target_pairs` declares (TRAMA's f_g, EMC's extrinsic learner).
- train/... row: after a round, once t_env - last_log_t >= log.interval_steps.
- checkpoint: after a round, once t_env - last_ckpt_t >= checkpoint.interval_steps; and at the end.
A method's own cadences that only it uses (EMC's curiosity decay, LAGMA's code-value pushes and VQ-VAE
steps) stay in the method with their own counters in its state.

A run is built by learn/build.py (every random stream derived from `cfg.seed`) and saved and resumed by
learn/checkpoint.py, so the same seed on the same machine gives the same metrics (apart from the wall-clock
column and throughput rows), and a resumed run continues exactly as if it had not stopped.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import torch

from trama_cli import schema
from trama_cli.config import Config, config_to_yaml
from trama_cli.devices import HOST, device_info, resolve_devices
from trama_cli.envs import close_env
from trama_cli.learn.build import Components, EnvFactory, build
from trama_cli.learn.checkpoint import checkpoint_state, restore
from trama_cli.learn.counters import Accumulator, Counters
from trama_cli.learn.episodes import Episodes
from trama_cli.learn.runner import EpisodeStats, run_episodes
from trama_cli.nets import linear
from trama_cli.nets.agent import epsilon_at
from trama_cli.nets.gru_sequence import resolved_kernel_on
from trama_cli.runs import MetricsWriter, RunFolder, atomic_write_text
from trama_cli.task_defaults import resolve
from trama_cli.threads import thread_settings
from trama_cli.trama.config import TramaConfig

# --- test runs ---------------------------------------------------------------------------------------------


def sim_ticks_info(env: object) -> dict[str, object]:
    """run.json's record of what the simulator ran compiled this session (envs/sim/compiled_ticks.py)."""
    if not hasattr(env, "compiled_mode"):
        return {}
    from trama_cli.envs.sim import compiled_ticks

    return {"sim_compiled": env.compiled_mode, "sim_compile_s": round(compiled_ticks.compile_seconds, 1)}


def compile_training_step(env: object, cfg: Config, remaining_steps: int) -> bool:
    """Under TRAMA_SIM_COMPILE's default ("auto"), compile the simulator's step for the training env where it pays
    (compiled_ticks.compiled_step_pays); True when asked. Other backends and the test env stay as they are."""
    if not hasattr(env, "use_compiled_step"):
        return False
    from trama_cli.envs.sim import compiled_ticks

    mode = compiled_ticks.compile_mode()
    built = mode == "auto" and remaining_steps < compiled_ticks.AUTO_MIN_STEPS and env.compiled_step_built()
    if not compiled_ticks.compiled_step_pays(mode, cfg.batch_envs, env.device, remaining_steps, built):
        return False
    env.use_compiled_step()
    return True


def episode_metrics(stats: EpisodeStats, task_labels: list[str]) -> dict[str, float]:
    """test/... keys over a round of greedy episodes, plus the per-task variants."""
    returns, won = stats.returns.double(), stats.won.double()
    out = {
        schema.TEST_RETURN_MEAN: float(returns.mean()),
        schema.TEST_RETURN_STD: float(returns.std(unbiased=False)),
        schema.TEST_WON_MEAN: float(won.mean()),
        schema.TEST_EP_LENGTH_MEAN: float(stats.lengths.double().mean()),
    }
    for task_id in sorted(set(stats.task_ids.tolist())):
        sel = stats.task_ids == task_id
        label = task_labels[task_id] if 0 <= task_id < len(task_labels) else str(task_id)
        out[schema.per_task_key(schema.TEST_RETURN_MEAN, label)] = float(returns[sel].mean())
        out[schema.per_task_key(schema.TEST_RETURN_STD, label)] = float(returns[sel].std(unbiased=False))
        out[schema.per_task_key(schema.TEST_WON_MEAN, label)] = float(won[sel].mean())
    return out


def run_test(c: Components) -> dict[str, float]:
    episodes, stats = run_episodes(
        c.test_env, c.agent, c.method, epsilon=0.0, test=True, generator=c.explore_gen,
        timeout_is_terminal=c.cfg.learner.timeout_is_terminal,
    )
    metrics = episode_metrics(stats, list(c.test_env.task_labels))
    metrics.update(c.method.test_metrics(episodes))
    return metrics


# --- the schedule (see the module docstring) ---------------------------------------------------------------


def vqvae_step_due(tc: TramaConfig, *, episodes_since_step: int, t_env: int) -> bool:
    """Whether a VQ-VAE optimiser step is due at this learner update."""
    if tc.vqvae_every_update_until_t_env is not None and t_env <= tc.vqvae_every_update_until_t_env:
        return True
    return episodes_since_step >= tc.vqvae_update_interval_episodes


def clustering_due(
    tc: TramaConfig, *, episodes_since_clustering: int, t_env_since_clustering: int, t_env: int, n_sequences: int,
    ever_clustered: bool,
) -> bool:
    """Whether to cluster now: after the start step, with enough sequences, every n_psi episodes or
    every cluster_interval_t_env steps when set (and at every chance until the first clustering succeeds,
    as the released code)."""
    if t_env < tc.cluster_start_t_env or n_sequences < tc.cluster_min_samples:
        return False
    if not ever_clustered or episodes_since_clustering >= tc.cluster_interval_episodes:
        return True
    return tc.cluster_interval_t_env is not None and t_env_since_clustering >= tc.cluster_interval_t_env


def after_store(c: Components, counters: Counters, slots: torch.Tensor, t_env: int, episode: int) -> dict[str, float]:
    """The method's hook on a stored round (`slots`), then a clustering when due; the rows to log."""
    rows = dict(c.method.on_episodes_stored(c.buffer, slots, t_env, episode))
    if "cluster" in c.method.scheduled and clustering_due(
        c.cfg.trama, episodes_since_clustering=episode - counters.last_cluster_episode,
        t_env_since_clustering=t_env - counters.last_cluster_t_env, t_env=t_env, n_sequences=len(c.buffer),
        ever_clustered=counters.ever_clustered,
    ):
        # both reset even when the result is rejected (released code)
        counters.last_cluster_episode, counters.last_cluster_t_env = episode, t_env
        cluster_rows = c.method.cluster(c.buffer)
        counters.ever_clustered |= bool(cluster_rows[schema.CLUSTER_ACCEPTED])
        rows.update(cluster_rows)
    return rows


def update_once(c: Components, counters: Counters, batch: Episodes, t_env: int, episode: int) -> dict[str, float]:
    """One learner update on a sampled batch with what is due around it; its train/... and method rows."""
    c.method.before_update(batch, t_env, episode)
    values = {f"train/{k}": v for k, v in c.learner.update(batch).items()}
    if "vqvae" in c.method.scheduled and vqvae_step_due(
        c.cfg.trama, episodes_since_step=episode - counters.last_vq_step_episode, t_env=t_env
    ):
        c.method.vqvae_step(batch)
        counters.last_vq_step_episode = episode
    # Method rows carry their own namespace (vqvae/..., predictor/...).
    values.update(c.method.after_update(batch, t_env, episode, c.buffer))
    if episode - counters.last_target_copy_episode >= c.cfg.learner.target_update_interval_episodes:
        c.learner.update_targets()
        counters.last_target_copy_episode = episode
    return values


# --- the loop ----------------------------------------------------------------------------------------------

ProgressFn = Callable[[Counters, dict[str, float]], None]


def train(
    cfg: Config,
    run: RunFolder,
    env_factory: EnvFactory,
    *,
    resume: bool = False,
    checkpoint: str = "latest",
    on_progress: ProgressFn | None = None,
    should_stop: Callable[[Counters], bool] | None = None,
    stop_requested: Callable[[], bool] | None = None,
    loggers: tuple[str, ...] = (),
) -> Counters:
    """Train until cfg.t_max env steps; returns the counters.

    With `resume`, training continues from the run's `checkpoint` (latest or a t_env step, see `restore`).
    `cfg` may leave per-task defaults null: they are resolved here (task_defaults.resolve) and config.yaml
    is rewritten with what runs, so a run needs no CLI.
    `should_stop(counters)` true after a round: return at once (as a kill would leave the run).
    `stop_requested()` true at a round boundary (e.g. after Ctrl-C, see learn/interrupt.py): write the
    latest checkpoint, then return, so a resume continues exactly from there.
    `loggers` (trama_cli/loggers.py) mirror every metrics.csv row to TensorBoard or W&B."""
    cfg = resolve_devices(resolve(cfg))  # per-task defaults; "auto" -> cuda or cpu (the CLI resolved both already)
    kernel = resolved_kernel_on(cfg.learner.gru_kernel, cfg.device)  # builds the CPU kernel before the clock starts
    c = build(cfg, env_factory)
    if run.config_path.read_text(encoding="utf-8") != config_to_yaml(cfg):  # config.yaml records what runs
        atomic_write_text(run.config_path, config_to_yaml(cfg))
    counters, acc = restore(c, run, env_factory, checkpoint) if resume else (Counters(), Accumulator())
    compile_training_step(c.env, cfg, cfg.t_max - counters.t_env)
    # What ran, not only what was asked: "auto" rounds differently where the kernel could not be built.
    # Threads too: CPU matmuls may round differently with another count, and the OpenMP settings decide
    # the speed on a shared machine (trama_cli/threads.py); the device and its name likewise.
    run.write_run_json(t_env=counters.t_env, wall_s=counters.wall_s,
                       extra={"gru_kernel": kernel, "cpu_matmul": linear.current(), **thread_settings(), **device_info(c.device),
                              "sim_device": str(getattr(c.env, "device", HOST))})
    metrics = MetricsWriter(run.metrics_path, keep_rows=counters.metrics_rows if resume else None)
    if loggers:
        from trama_cli.loggers import open_mirrors
        from trama_cli.runs import read_metrics

        metrics.mirrors = open_mirrors(loggers, run.path, cfg, read_metrics(run.metrics_path))
    session_start = time.monotonic()
    wall0 = counters.wall_s
    anneal = cfg.explore.epsilon_anneal_steps
    b = cfg.batch_envs
    last_test: dict[str, float] = {}

    def wall() -> float:
        return wall0 + time.monotonic() - session_start

    def log(values: dict[str, float]) -> None:
        metrics.write(counters.t_env, counters.episode, wall(), values)
        counters.metrics_rows = metrics.rows

    def save() -> None:
        counters.wall_s = wall()
        counters.last_ckpt_t = counters.t_env
        state = checkpoint_state(c, counters, acc)
        buffer_state = c.buffer.state_dict() if cfg.checkpoint.save_buffer else None
        run.save_checkpoint(counters.t_env, state, buffer_state, cfg.checkpoint.keep_last)
        run.write_run_json(t_env=counters.t_env, wall_s=counters.wall_s, extra=sim_ticks_info(c.env))

    def test_now() -> dict[str, float]:
        values = run_test(c)
        counters.last_test_t = counters.t_env
        log(values)
        if values[schema.TEST_RETURN_MEAN] > counters.best_test_return:
            counters.best_test_return = values[schema.TEST_RETURN_MEAN]
            counters.wall_s = wall()
            run.save_best(checkpoint_state(c, counters, acc))  # "best" = highest greedy test return
        return values

    try:
        while counters.t_env < cfg.t_max:
            if stop_requested is not None and stop_requested():
                if counters.last_ckpt_t != counters.t_env or not run.checkpoint_steps():
                    save()
                return counters
            if counters.last_test_t < 0 or counters.t_env - counters.last_test_t >= cfg.test.interval_steps:
                last_test = test_now()

            epsilon = epsilon_at(counters.t_env, cfg.explore.epsilon_start, cfg.explore.epsilon_finish, anneal)
            episodes, stats = run_episodes(
                c.env, c.agent, c.method, epsilon=epsilon, test=False, generator=c.explore_gen,
                timeout_is_terminal=cfg.learner.timeout_is_terminal,
            )
            slots = c.buffer.insert(episodes)
            counters.t_env += int(stats.lengths.sum())
            acc.returns += stats.returns.tolist()
            acc.won += stats.won.float().tolist()
            stored_rows = after_store(c, counters, slots, counters.t_env, counters.episode + b)
            if stored_rows:  # e.g. cluster/... after a clustering round, logged as they happen
                log(stored_rows)

            # learner.updates_per_episode (the paper's 1) updates per collected episode keep the ratio at any B.
            for _ in range(b):
                counters.episode += 1
                if len(c.buffer) < cfg.learner.batch_size_episodes:
                    continue
                for _ in range(cfg.learner.updates_per_episode):  # each round sees the same counters
                    batch = c.buffer.sample(cfg.learner.batch_size_episodes, c.sample_gen).to(c.device)
                    values = update_once(c, counters, batch, counters.t_env, counters.episode)
                    for k, v in values.items():
                        acc.learner[k] = acc.learner.get(k, 0.0) + v
                    acc.updates += 1

            if counters.t_env - counters.last_log_t >= cfg.log.interval_steps:
                log(_train_rows(acc, epsilon, counters.t_env, wall()))
                counters.last_log_t = counters.t_env
                acc = Accumulator(t_env_at_last_log=counters.t_env, wall_at_last_log=wall())
            if counters.t_env - counters.last_ckpt_t >= cfg.checkpoint.interval_steps:
                save()
            if on_progress is not None:
                on_progress(counters, {"epsilon": epsilon, **last_test})
            if should_stop is not None and should_stop(counters):
                return counters

        if counters.last_test_t != counters.t_env:  # the final policy is always tested
            last_test = test_now()
        if counters.last_ckpt_t != counters.t_env or not run.checkpoint_steps():
            save()
        if on_progress is not None:
            on_progress(counters, last_test)
        return counters
    finally:
        metrics.close()
        for env in (c.env, c.test_env):  # the sc2 backend's games end with the run, not at interpreter exit
            close_env(env)


def _train_rows(acc: Accumulator, epsilon: float, t_env: int, wall_s: float) -> dict[str, float]:
    rows: dict[str, float] = {}
    if acc.returns:
        rows[schema.TRAIN_RETURN_MEAN] = float(np.mean(acc.returns))
        rows[schema.TRAIN_WON_MEAN] = float(np.mean(acc.won))
    rows[schema.TRAIN_EPSILON] = float(epsilon)
    if acc.updates:
        for key, total in acc.learner.items():
            rows[key] = total / acc.updates
    elapsed = wall_s - acc.wall_at_last_log
    if elapsed > 0:
        rows[schema.CHARTS_SPS] = (t_env - acc.t_env_at_last_log) / elapsed
    return rows
