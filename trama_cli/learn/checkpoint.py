"""Checkpoints of a run: the state a checkpoint holds, the checks that it fits, and `restore`.

A run resumed from a checkpoint continues exactly as if it had not stopped: networks, targets, optimiser,
counters, buffer, every generator and the env RNG (when the env offers `resume_state`) are restored.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Protocol, runtime_checkable

import torch

from trama_cli.config import Config, config_to_yaml
from trama_cli.envs.api import BatchedEnv
from trama_cli.errors import UserError, warn
from trama_cli.learn.build import Components, EnvFactory, derive_seed
from trama_cli.learn.counters import Accumulator, Counters
from trama_cli.learn.learner import QLearner
from trama_cli.learn.methods import EnvSpec, Method
from trama_cli.runs import RunFolder, load_checkpoint_file

CHECKPOINT_FORMAT = 1
MODEL_FORMAT = "trama-model-1"
"""`format` of a model file (RUN_DIR/model.pt, `trama export-model`)."""


@runtime_checkable
class SupportsResume(Protocol):
    """Optional env capability: an env that can save and restore what its future episodes depend on
    (its generator, and anything fixed at an env's first reset such as SMACv2's reward scale) is resumed exactly."""

    def resume_state(self) -> dict[str, Any]: ...

    def load_resume_state(self, state: dict[str, Any]) -> None: ...


def _env_rng(env: BatchedEnv) -> dict[str, Any] | None:
    return env.resume_state() if isinstance(env, SupportsResume) else None


def checkpoint_state(c: Components, counters: Counters, acc: Accumulator) -> dict[str, Any]:
    return {
        "format": CHECKPOINT_FORMAT,
        "method": c.cfg.method,
        "spec": dataclasses.asdict(c.spec),
        "counters": dataclasses.asdict(counters),
        "accumulator": dataclasses.asdict(acc),
        "learner": c.learner.state_dict(),
        "method_state": c.method.state_dict(),
        "rng": {
            "explore": c.explore_gen.get_state(),
            "sample": c.sample_gen.get_state(),
            "env": _env_rng(c.env),
            "test_env": _env_rng(c.test_env),
        },
    }


def model_file_state(agent: torch.nn.Module, method: Method, cfg: Config, spec: EnvSpec, t_env: int) -> dict[str, Any]:
    """A model file (`trama export-model`): what greedy evaluation needs and nothing else, i.e. the agent,
    the method's `policy_state_dict` and the config; no optimiser, target network, generator or buffer.
    Tensors and plain containers only, so it loads through the same weights-only loader as checkpoints."""
    return {
        "format": MODEL_FORMAT,
        "method": cfg.method,
        "spec": dataclasses.asdict(spec),
        "t_env": int(t_env),
        "config": config_to_yaml(cfg),
        "agent": agent.state_dict(),
        "method_policy": method.policy_state_dict(),
    }


def check_compatible(state: dict[str, Any], method: str, spec: EnvSpec, where: str) -> None:
    if state.get("format") == MODEL_FORMAT:
        if "agent" not in state:
            raise UserError(f"{where} is not a trama model file; export it again with `trama export-model`")
    elif state.get("format") != CHECKPOINT_FORMAT or "learner" not in state:
        raise UserError(f"{where} is not a trama checkpoint of format {CHECKPOINT_FORMAT}; pick another checkpoint")
    if state.get("method") != method:
        raise UserError(f"{where} was saved by method {state.get('method')!r}, the run says {method!r}; the run folder is inconsistent")
    saved = state.get("spec", {})
    for key in ("n_agents", "n_actions", "obs_dim", "state_dim"):
        if saved.get(key) != getattr(spec, key):
            raise UserError(
                f"{where} was trained with {key}={saved.get(key)}, this task has {getattr(spec, key)}; "
                "use a task with the same shapes"
            )


def load_model_state(c_learner: QLearner, method: Method, state: dict[str, Any], where: str) -> None:
    """A checkpoint's networks and method state, or a model file's agent and method policy (greedy use only)."""
    try:
        if state.get("format") == MODEL_FORMAT:
            c_learner.agent.load_state_dict(state["agent"])
            method.load_policy_state_dict(state["method_policy"])
            return
        c_learner.load_state_dict(state["learner"])
        method.load_state_dict(state["method_state"])
    except (KeyError, RuntimeError, ValueError, TypeError) as err:
        raise UserError(f"{where} does not fit this configuration ({type(err).__name__}); pick another checkpoint") from None


def _load_env_state(env: BatchedEnv, saved: dict[str, Any] | None) -> bool:
    """Restore an env's resume state; False where it cannot: none saved, an env without the capability, or
    one saved by the simulator on another device (a run moved with --sim-device)."""
    if saved is None or not isinstance(env, SupportsResume):
        return False
    try:
        env.load_resume_state(saved)
    except ValueError:
        return False
    return True


def saved_counters(state: dict[str, Any]) -> Counters:
    """A checkpoint's loop counters. One saved before the loop kept the whole schedule holds the target-copy
    counter in the learner's state and TRAMA's VQ-VAE and clustering counters in the method's: moved here."""
    saved = dict(state["counters"])
    if "last_target_copy_episode" not in saved:
        saved["last_target_copy_episode"] = int(state["learner"]["last_target_update_episode"])
        method_counters = state["method_state"].get("counters", {})  # TRAMA's; other methods had none of these
        for key in ("last_vq_step_episode", "last_cluster_episode", "last_cluster_t_env"):
            saved[key] = int(method_counters.get(key, 0))
        saved["ever_clustered"] = bool(method_counters.get("ever_clustered", False))
    return Counters(**saved)


def restore(
    c: Components, run: RunFolder, env_factory: EnvFactory, checkpoint: str = "latest"
) -> tuple[Counters, Accumulator]:
    """Load the run's `checkpoint` (latest, or a t_env step) into the components; the counters to go on from.

    A run stopped before its first checkpoint starts over from t_env 0 (its rows are cut on resume).
    Checkpoints after the one resumed from are removed: the resumed run writes their t_env range anew."""
    if checkpoint == "latest" and not run.checkpoint_steps():
        return Counters(), Accumulator()
    path, state = run.load_state(checkpoint)
    check_compatible(state, c.cfg.method, c.spec, str(path))
    load_model_state(c.learner, c.method, state, str(path))
    buffer_file = path / "buffer.pt"
    if buffer_file.is_file():
        try:
            c.buffer.load_state_dict(load_checkpoint_file(buffer_file))
        except (KeyError, ValueError, RuntimeError) as err:
            raise UserError(f"{buffer_file} does not fit this run ({err}); delete it to resume with an empty buffer") from None
    elif c.cfg.checkpoint.save_buffer:
        warn(f"{path} has no replay buffer (only the latest checkpoint keeps one); the run goes on with an "
             "empty buffer, so it will not match an uninterrupted run")
    discarded = run.discard_checkpoints_after(int(path.name))
    if discarded:
        warn(f"removed the checkpoints at t_env {', '.join(map(str, discarded))}: the run continues from {path.name}")
    rng = state["rng"]
    c.explore_gen.set_state(rng["explore"])
    c.sample_gen.set_state(rng["sample"])
    counters = saved_counters(state)
    if not _load_env_state(c.env, rng["env"]):
        # The env cannot restore its generator: reseed it from the episode count, so a resumed run does
        # not replay the episodes it started with (still deterministic, but not identical to no stop).
        c.env = env_factory(c.cfg.task, c.cfg.batch_envs, derive_seed(c.cfg.seed, "env") + counters.episode)
    if not _load_env_state(c.test_env, rng["test_env"]):
        c.test_env = env_factory(c.cfg.task, c.cfg.test.episodes, derive_seed(c.cfg.seed, "test_env") + counters.t_env)
    return counters, Accumulator(**state["accumulator"])
