"""The run configuration: typed, frozen dataclasses whose defaults are the paper's values.

Every field's docstring is its help text. `apply_overrides(cfg, ["learner.lr=1e-4"])` returns a new
config with type-checked values; `config_from_dict(config_to_dict(cfg)) == cfg` (that is how
config.yaml is written and read back). Units are part of the names (`..._steps` = env steps,
`..._episodes` = collected episodes).
"""

from __future__ import annotations

import dataclasses
import re
import types
import typing
from dataclasses import dataclass, field, fields, is_dataclass, replace
from typing import Any

import yaml

from trama_cli.baselines.config import EmcConfig, LagmaConfig
from trama_cli.baselines.ldsa_config import LdsaConfig
from trama_cli.baselines.maser_config import MaserConfig
from trama_cli.baselines.riskq_config import RiskqConfig
from trama_cli.baselines.rode_config import RodeConfig
from trama_cli.baselines.updet_config import UpdetConfig
from trama_cli.errors import UserError
from trama_cli.methods import method_names
from trama_cli.nets.kernel_names import CPU_MATMULS, GRU_KERNELS
from trama_cli.presets import check_preset
from trama_cli.trama.config import TramaConfig


@dataclass(frozen=True)
class AgentConfig:
    """The parameter-shared recurrent Q-network (paper, Table "Hyperparameter settings")."""

    hidden_dim: int = 64
    """Width of the input layer and of the GRU."""


@dataclass(frozen=True)
class ExploreConfig:
    """Epsilon-greedy exploration over available actions (linear in env steps)."""

    epsilon_start: float = 1.0
    """Epsilon at t_env = 0."""

    epsilon_finish: float = 0.05
    """Epsilon after the anneal."""

    epsilon_anneal_steps: int | None = None
    """Env steps of the linear anneal; None = the task's value (`trama tasks` lists it), filled in before a
    run starts (trama_cli/task_defaults.py)."""


DEVICE_PATTERN = re.compile(r"auto|cpu|cuda(:[0-9]+)?")  # what trama_cli/devices.py resolves


@dataclass(frozen=True)
class LearnerConfig:
    """Double-Q one-step TD learning of the factorised joint value (PyMARL defaults used by the paper)."""

    gamma: float = 0.99
    """Discount factor."""

    lr: float = 5e-4
    """RMSprop learning rate."""

    optim_alpha: float = 0.99
    """RMSprop smoothing constant."""

    optim_eps: float = 1e-5
    """RMSprop epsilon."""

    grad_norm_clip: float = 10.0
    """Global gradient-norm clip over every network the RL optimiser trains."""

    batch_size_episodes: int = 32
    """Episodes per learner update; training starts once the buffer holds this many."""

    target_update_interval_episodes: int = 200
    """Hard copy of online into target networks every this many collected episodes."""

    updates_per_episode: int = 1
    """Learner updates per collected episode, each on a fresh batch (the paper's ratio is 1; EMC's released code
    makes 2, its `num_circle`, which `--preset released` sets for EMC)."""

    double_q: bool = True
    """Pick the bootstrap action with the online network, value it with the target network."""

    gru_kernel: str = "auto"
    """How the learner unrolls the agent's (and TRAMA's predictor's) GRU over a batch: "auto" = on the CPU the
    compiled kernel of nets/gru_kernel.cpp where it builds (g++ and ninja; faster updates, see the README's
    "Measured" section), else torch's, and on CUDA torch's (cuDNN); "cpp" = the CPU kernel or an error;
    "aten" = torch's nn.GRU. The same maths up to float rounding."""

    cpu_matmul: str = "auto"
    """Which library runs the networks' larger CPU matrix products (nets/linear.py): "auto" = oneDNN on
    x86-64 where torch has it (2-2.5x MKL's speed on AMD cores, where MKL takes its AVX2 path), else
    torch's default; "onednn"; "aten" = torch's default (MKL), as every run before this setting existed.
    The same maths up to float rounding; a run keeps its choice on resume, and a config.yaml written before
    this setting existed reads as "aten" (load_config_yaml)."""

    timeout_is_terminal: bool = True
    """True: an episode that hits the time limit is terminal, no bootstrap (the authors' code and every
    PyMARL SMAC result: continuing_episode False; the paper is silent). False: the time-limit rule,
    bootstrap from the last state (stored terminated = terminated and not episode_limit)."""


@dataclass(frozen=True)
class MixerConfig:
    """Mixing networks: QMIX and QPLEX (dmaq_qatten) sizes from the authors' configs."""

    embed_dim: int = 32
    """QMIX mixing embedding / QPLEX attention embedding."""

    hypernet_embed: int = 64
    """Hidden width of the hypernetworks (QMIX 2-layer hypernets, QPLEX attention queries)."""

    n_heads: int = 4
    """QPLEX attention heads."""

    n_kernels: int = 4
    """QPLEX advantage (DMAQ-SI) kernels."""

    attention_reg_coef: float = 0.0
    """QPLEX attention-logit regulariser weight; 0 = the paper's objective, 0.001 = the authors' code."""


@dataclass(frozen=True)
class BufferConfig:
    """Episode replay buffer."""

    capacity_episodes: int = 5000
    """Episodes kept (FIFO); sampling is uniform over the stored ones."""

    obs_dtype: str = "float16"
    """Storage precision of observations and states: "float16" (measured safe, see benchmarks) or "float32"."""


@dataclass(frozen=True)
class TestConfig:
    """Greedy test runs during training."""

    interval_steps: int = 10_000
    """Env steps between test runs (one also runs at t_env = 0)."""

    episodes: int = 32
    """Greedy episodes per test run."""


@dataclass(frozen=True)
class LogConfig:
    """Training-side logging into metrics.csv."""

    interval_steps: int = 2_000
    """Env steps between train/... rows (averaged over the episodes since the last row)."""


@dataclass(frozen=True)
class CheckpointConfig:
    """Periodic checkpoints under checkpoints/<t_env>/ plus checkpoints/best."""

    interval_steps: int = 200_000
    """Env steps between checkpoints (one is also written at the end)."""

    keep_last: int = 3
    """Numbered checkpoints kept; older ones are deleted (best is kept apart)."""

    save_buffer: bool = True
    """Save the replay buffer with the latest checkpoint, so --resume continues exactly."""


@dataclass(frozen=True)
class EnvConfig:
    """Environment backend."""

    backend: str = "sim"
    """"sim" = the embedded batched simulator; "sc2" = real SMACv2 (optional dependency)."""

    sim_device: str = "cpu"
    """Device of the simulator (backend sim): cpu, cuda, cuda:N or auto. cpu by default: at small B a GPU
    spends its time launching the simulator's many small ops; a large B is where the GPU pays."""





def resolve_method(name: str) -> str:
    """The method called `name`, case-insensitive like task names; UserError listing the choices otherwise."""
    method = name.strip().lower()
    names = method_names()
    if method not in names:
        raise UserError(f"unknown method {name!r}; choose one of: {', '.join(names)}")
    return method


@dataclass(frozen=True)
class Config:
    """One training run. Top-level keys name the run; sections hold the hyperparameters."""

    task: str = "surcomb4"
    """Task name from the task registry (`trama tasks`)."""

    method: str = "trama"
    """Learning method: trama (the paper's method) or a baseline; `trama train --help` lists them (the registry,
    trama_cli/methods/__init__.py)."""

    seed: int = 0
    """Root seed; every random stream of the run derives from it."""

    t_max: int = 5_000_000
    """Env steps to train for (summed over the batch of envs)."""

    batch_envs: int = 8
    """B environments stepped in lock-step; B learner updates follow each round of B episodes."""

    device: str = "auto"
    """Device of the networks and the learner (TRAMA's modules included): auto (cuda when available), cpu,
    cuda or cuda:N; resolved to a concrete device when the run is made (trama_cli/devices.py)."""

    label: str = ""
    """Display label for grouping runs (method, preset and ablations, e.g. "trama-released+no-init"); "" = the
    method name."""

    preset: str = "paper"
    """The preset the run started from (trama_cli/presets.py): "paper" (the defaults) or "released" (the
    authors' released code). Its values were applied before --set; every resolved value is in this file."""

    agent: AgentConfig = field(default_factory=AgentConfig)
    explore: ExploreConfig = field(default_factory=ExploreConfig)
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    mixer: MixerConfig = field(default_factory=MixerConfig)
    buffer: BufferConfig = field(default_factory=BufferConfig)
    test: TestConfig = field(default_factory=TestConfig)
    log: LogConfig = field(default_factory=LogConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    env: EnvConfig = field(default_factory=EnvConfig)
    trama: TramaConfig = field(default_factory=TramaConfig)
    emc: EmcConfig = field(default_factory=EmcConfig)
    lagma: LagmaConfig = field(default_factory=LagmaConfig)
    maser: MaserConfig = field(default_factory=MaserConfig)
    ldsa: LdsaConfig = field(default_factory=LdsaConfig)
    rode: RodeConfig = field(default_factory=RodeConfig)
    riskq: RiskqConfig = field(default_factory=RiskqConfig)
    updet: UpdetConfig = field(default_factory=UpdetConfig)

    @property
    def display_label(self) -> str:
        return self.label or self.method


def validate(cfg: Config) -> None:
    """Raise UserError naming the value and the fix for settings no run can use."""
    positive = {
        "t_max": cfg.t_max,
        "batch_envs": cfg.batch_envs,
        "agent.hidden_dim": cfg.agent.hidden_dim,
        "learner.batch_size_episodes": cfg.learner.batch_size_episodes,
        "learner.target_update_interval_episodes": cfg.learner.target_update_interval_episodes,
        "learner.updates_per_episode": cfg.learner.updates_per_episode,
        "buffer.capacity_episodes": cfg.buffer.capacity_episodes,
        "test.interval_steps": cfg.test.interval_steps,
        "test.episodes": cfg.test.episodes,
        "log.interval_steps": cfg.log.interval_steps,
        "checkpoint.interval_steps": cfg.checkpoint.interval_steps,
        "checkpoint.keep_last": cfg.checkpoint.keep_last,
        "mixer.embed_dim": cfg.mixer.embed_dim,
        "mixer.n_heads": cfg.mixer.n_heads,
        "mixer.n_kernels": cfg.mixer.n_kernels,
    }
    own_flag = {"t_max": "--t-max", "batch_envs": "--batch-envs"}  # `trama train` flags of their own
    for path, value in positive.items():
        if value < 1:
            fix = f"pass {own_flag[path]} <positive int>" if path in own_flag else f"set --set {path}=<positive int>"
            raise UserError(f"{path} must be >= 1 (got {value}); {fix}")
    if cfg.learner.batch_size_episodes > cfg.buffer.capacity_episodes:
        raise UserError(
            f"learner.batch_size_episodes ({cfg.learner.batch_size_episodes}) exceeds buffer.capacity_episodes "
            f"({cfg.buffer.capacity_episodes}); lower the batch or raise the capacity"
        )
    if cfg.learner.gru_kernel not in GRU_KERNELS:
        choices = f"{', '.join(GRU_KERNELS[:-1])} or {GRU_KERNELS[-1]}"
        raise UserError(f"learner.gru_kernel must be {choices} (got {cfg.learner.gru_kernel!r})")
    if cfg.learner.cpu_matmul not in CPU_MATMULS:
        choices = f"{', '.join(CPU_MATMULS[:-1])} or {CPU_MATMULS[-1]}"
        raise UserError(f"learner.cpu_matmul must be {choices} (got {cfg.learner.cpu_matmul!r})")
    if cfg.buffer.obs_dtype not in ("float16", "float32"):
        raise UserError(f"buffer.obs_dtype must be float16 or float32 (got {cfg.buffer.obs_dtype!r})")
    if cfg.explore.epsilon_anneal_steps is not None and cfg.explore.epsilon_anneal_steps < 1:
        raise UserError("explore.epsilon_anneal_steps must be >= 1 or null")
    if not 0.0 <= cfg.learner.gamma <= 1.0:
        raise UserError(f"learner.gamma must be in [0, 1] (got {cfg.learner.gamma})")
    check_preset(cfg.preset)
    for path, value in (("device", cfg.device), ("env.sim_device", cfg.env.sim_device)):
        if not DEVICE_PATTERN.fullmatch(value):
            raise UserError(f"{path} must be auto, cpu, cuda or cuda:N (got {value!r})")
    if cfg.env.backend not in ("sim", "sc2"):  # trama_cli.envs.BACKENDS, not imported here to stay light
        raise UserError(f"env.backend must be sim or sc2 (got {cfg.env.backend!r}); e.g. --backend sim")


# ---------------------------------------------------------------------------------------------------------
# dict / yaml round trip and --set overrides


def config_to_dict(cfg: Any) -> dict[str, Any]:
    return dataclasses.asdict(cfg)


def config_to_yaml(cfg: Config) -> str:
    return yaml.safe_dump(config_to_dict(cfg), sort_keys=False)


def config_from_dict(data: dict[str, Any], cls: type = Config, prefix: str = "") -> Any:
    """Build `cls` from a nested dict, rejecting unknown keys and values of the wrong type."""
    if not isinstance(data, dict):
        raise UserError(f"config section {prefix or '<root>'} must be a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise UserError(f"unknown config key {prefix}{unknown[0]}; valid keys here: {', '.join(sorted(names))}")
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        path = f"{prefix}{name}"
        tp = hints[name]
        if is_dataclass(tp):
            kwargs[name] = config_from_dict(value, tp, prefix=f"{path}.")
        else:
            kwargs[name] = _coerce(value, tp, path)
    return cls(**kwargs)


def load_config_yaml(text: str) -> Config:
    """A config.yaml (a run folder's, a model's, one `trama sweep` wrote). One written before
    learner.cpu_matmul existed reads it as "aten": its run's products were torch's own, so its resume and its
    evaluations stay what they were."""
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise UserError(f"config.yaml is not valid YAML ({err.__class__.__name__}); restore it or rerun") from None
    data = data or {}
    learner = data.get("learner") if isinstance(data, dict) else None
    if isinstance(learner, dict) and "cpu_matmul" not in learner:
        data = {**data, "learner": {**learner, "cpu_matmul": "aten"}}
    return config_from_dict(data)


def apply_overrides(cfg: Config, overrides: list[str]) -> Config:
    """Return `cfg` with each "a.b=value" applied; the value is parsed as YAML and type-checked."""
    for item in overrides:
        if "=" not in item:
            raise UserError(f"override {item!r} must look like section.key=value (e.g. learner.lr=1e-4)")
        path, raw = item.split("=", 1)
        parts = path.strip().split(".")
        try:
            value = yaml.safe_load(raw) if raw.strip() else ""
        except yaml.YAMLError:
            value = raw
        cfg = _set_path(cfg, parts, value, path.strip())
    return cfg


def apply_values(cfg: Config, values: dict[str, Any]) -> Config:
    """Return `cfg` with each dotted path set to its (already parsed) value, type-checked as --set does."""
    for path, value in values.items():
        cfg = _set_path(cfg, path.split("."), value, path)
    return cfg


def _set_path(obj: Any, parts: list[str], value: Any, full: str) -> Any:
    names = [f.name for f in fields(obj)]
    head = parts[0]
    if head not in names:
        raise UserError(f"unknown config key {full!r}: {head!r} is not one of {', '.join(names)}")
    hints = typing.get_type_hints(type(obj))
    tp = hints[head]
    if len(parts) == 1:
        if is_dataclass(tp):
            raise UserError(f"{full!r} is a section; set one of its keys, e.g. {full}.{fields(tp)[0].name}=...")
        return replace(obj, **{head: _coerce(value, tp, full)})
    if not is_dataclass(tp):
        raise UserError(f"unknown config key {full!r}: {head!r} is a value, not a section")
    return replace(obj, **{head: _set_path(getattr(obj, head), parts[1:], value, full)})


def _coerce(value: Any, tp: Any, path: str) -> Any:
    """Check `value` against the annotation `tp`; ints are accepted for floats, strings stay strings."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(tp)
        if value is None and type(None) in options:
            return None
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return _coerce(value, option, path)
            except UserError as err:
                errors.append(str(err))
        raise UserError(f"{path} expects {_type_name(tp)}, got {value!r}")
    if origin in (tuple, list):
        if not isinstance(value, list | tuple):
            raise UserError(f"{path} expects a list, got {value!r}")
        (item_tp, *_rest) = typing.get_args(tp) or (Any,)
        items = [_coerce(v, item_tp, path) for v in value]
        return tuple(items) if origin is tuple else items
    if tp is Any:
        return value
    if tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():  # "5e6" style step counts
            return int(value)
        if isinstance(value, str):
            try:
                return int(float(value)) if float(value).is_integer() else _fail(value, tp, path)
            except ValueError:
                pass
    elif tp is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
        if isinstance(value, str):  # PyYAML reads "1e-4" (no dot) as a string
            try:
                return float(value)
            except ValueError:
                pass
    elif tp is str:
        if isinstance(value, str):
            return value
        if isinstance(value, int | float) and not isinstance(value, bool):
            return str(value)
    return _fail(value, tp, path)


def _fail(value: Any, tp: Any, path: str) -> Any:
    raise UserError(f"{path} expects {_type_name(tp)}, got {value!r}")


def _type_name(tp: Any) -> str:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return " or ".join(_type_name(t) for t in typing.get_args(tp))
    if tp is type(None):
        return "null"
    return getattr(tp, "__name__", str(tp))
