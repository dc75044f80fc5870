"""The grid of a sweep: tasks x methods x seeds x variants (override sets), from a YAML file or flags.

A grid file:

    tasks: surcomb4,resurcomb4        # a list, or a SPEC as in ood-eval (ood1..ood5)
    methods: [trama, qplex, qmix]
    seeds: 0..3                       # a list, an int, or a SPEC (0..3, 0,2,5)
    t_max: 1000000
    batch_envs: 8                     # optional
    preset: released                  # optional, as `trama train --preset` (default paper)
    set: [trama.cluster_start_t_env=30000]       # --set items for every run
    variants:                         # optional axis; each a list of --set items (or a mapping)
      - []
      - [learner.lr=1e-4, label=qmix-lr1e-4]

Each grid point is resolved exactly as `trama train` resolves its options
(learn/experiment.py `resolve_new_config`) and lands in the folder `trama train` would name (`run_dir_for`), so the sweep's
child process `trama train ...` makes the very config the sweep validated.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shlex
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import yaml

from trama_cli.config import Config, config_to_dict
from trama_cli.errors import UserError

GRID_KEYS = ("tasks", "methods", "seeds", "t_max", "batch_envs", "preset", "set", "variants")


@dataclass(frozen=True)
class GridSpec:
    """What the user asked for, before expansion."""

    tasks: tuple[str, ...]
    methods: tuple[str, ...]
    seeds: tuple[int, ...]
    t_max: int | None = None
    batch_envs: int | None = None
    common: tuple[str, ...] = ()
    """--set items applied to every run (before each variant's)."""
    variants: tuple[tuple[str, ...], ...] = ((),)
    preset: str = "paper"

    def digest(self) -> str:
        """Short stable id of the grid apart from t_max (raising t_max keeps the sweep's folder)."""
        data = json.dumps(dataclasses.asdict(replace(self, t_max=None)), sort_keys=True)
        return hashlib.sha1(data.encode()).hexdigest()[:8]


@dataclass(frozen=True)
class PlannedRun:
    """One grid point, resolved: the arguments `trama train` gets, its config and its folder."""

    task: str
    method: str
    seed: int
    overrides: tuple[str, ...]
    t_max: int | None
    batch_envs: int | None
    preset: str
    cfg: Config
    path: Path
    key: str
    """The run folder relative to the runs dir, e.g. "surcomb4/qmix/qmix_seed0"."""

    def new_run_args(self, runs_dir: Path) -> list[str]:
        """`trama train` arguments that create this run (the same resolution as `resolve`)."""
        args = [self.task, "--method", self.method, "--seed", str(self.seed), "--runs-dir", str(runs_dir)]
        if self.t_max is not None:
            args += ["--t-max", str(self.t_max)]
        if self.batch_envs is not None:
            args += ["--batch-envs", str(self.batch_envs)]
        if self.preset != "paper":
            args += ["--preset", self.preset]
        for item in self.overrides:
            args += ["--set", item]
        return args

    def config_args(self, config_file: Path, runs_dir: Path) -> list[str]:
        """`trama train` arguments that create this run from its resolved config, written to `config_file`
        (the sweep passes the Config itself rather than turning it back into options)."""
        return ["--config", str(config_file), "--runs-dir", str(runs_dir)]

    def resume_args(self) -> list[str]:
        return ["--resume", str(self.path), "--t-max", str(self.cfg.t_max)]


# --- parsing -----------------------------------------------------------------------------------------------


def parse_seeds(spec: str | int | list[Any]) -> tuple[int, ...]:
    """"0..3" -> (0, 1, 2, 3); "0,2,5"; an int; a list of ints. Duplicates dropped, order kept."""
    if isinstance(spec, bool):
        raise UserError(f"seeds must be integers, got {spec!r}; e.g. --seeds 0..3")
    if isinstance(spec, int):
        return (spec,)
    tokens = [str(t).strip() for t in spec] if isinstance(spec, list) else str(spec).split(",")
    seeds: list[int] = []
    for token in (t.strip() for t in tokens):
        lo, sep, hi = token.partition("..")
        try:
            values = range(int(lo), int(hi) + 1) if sep else [int(token)]
        except ValueError:
            raise UserError(f"seed {token!r} is not an integer or a range; write e.g. --seeds 0..3 or 0,2,5") from None
        if sep and int(lo) > int(hi):
            raise UserError(f"seed range {token!r} runs backwards; write the lower end first, e.g. {hi}..{lo}")
        seeds += [s for s in values if s not in seeds]
    if not seeds:
        raise UserError("no seeds given; e.g. --seeds 0..3")
    return tuple(seeds)


def parse_tasks(spec: str | list[str]) -> tuple[str, ...]:
    from trama_cli.analysis.specs import ID_TOKEN, parse_task_spec

    tasks = parse_task_spec(spec if isinstance(spec, str) else ",".join(map(str, spec)))
    if ID_TOKEN in tasks:
        raise UserError("`id` means a run's own task in ood-eval; a sweep needs task names, e.g. --tasks surcomb4")
    return tuple(tasks)


def parse_methods(spec: str | list[str]) -> tuple[str, ...]:
    from trama_cli.learn.registry import check_method

    items = spec.split(",") if isinstance(spec, str) else [str(m) for m in spec]
    methods = tuple(dict.fromkeys(m.strip() for m in items if m.strip()))
    if not methods:
        raise UserError("no methods given; e.g. --methods trama,qplex,qmix")
    for m in methods:
        check_method(m)
    return methods


def _set_items(value: Any, where: str) -> tuple[str, ...]:
    """A list of "a.b=v" strings, or a mapping {a.b: v} (values written back as YAML flow text)."""
    if value is None:
        return ()
    if isinstance(value, dict):
        # JSON is YAML, so --set parses each value back to what the file said.
        return tuple(f"{k}={v if isinstance(v, str) else json.dumps(v)}" for k, v in value.items())
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not all(isinstance(v, str) and "=" in v for v in value):
        raise UserError(f"{where} must be a list of section.key=value items (e.g. [learner.lr=1e-4]); got {value!r}")
    return tuple(value)


def parse_variant_flag(text: str) -> tuple[str, ...]:
    """One --variant: --set items separated by spaces, e.g. 'learner.lr=1e-4 label=qmix-lr'."""
    return _set_items(shlex.split(text), f"--variant {text!r}")


def load_grid_file(path: Path) -> dict[str, Any]:
    """The grid file's keys (unparsed); UserError for a missing file, bad YAML or an unknown key."""
    try:
        data = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise UserError(f"grid file {path} does not exist; pass a YAML file or use --tasks/--methods/--seeds") from None
    except yaml.YAMLError as err:
        raise UserError(f"grid file {path} is not valid YAML ({err.__class__.__name__}); fix it") from None
    if not isinstance(data, dict):
        raise UserError(f"grid file {path} must be a mapping with keys {', '.join(GRID_KEYS)}")
    unknown = sorted(set(data) - set(GRID_KEYS))
    if unknown:
        raise UserError(f"unknown key {unknown[0]!r} in grid file {path}; valid keys: {', '.join(GRID_KEYS)}")
    return data


def make_grid(file_values: dict[str, Any], **flags: Any) -> GridSpec:
    """A GridSpec from the grid file's values with the flags that were given (not None) on top.

    flags: tasks, methods, seeds (strings as typed), t_max, batch_envs, preset, common (list of --set items,
    added after the file's `set`), variants (list of --variant strings, replacing the file's)."""
    values = {k: v for k, v in file_values.items()}
    for key in ("tasks", "methods", "seeds", "t_max", "batch_envs", "preset"):
        if flags.get(key) is not None:
            values[key] = flags[key]
    missing = [k for k in ("tasks", "methods", "seeds") if values.get(k) in (None, "", [])]
    if missing:
        raise UserError(f"the grid needs {', '.join(missing)}; give --{missing[0]} (e.g. --tasks surcomb4 "
                        "--methods qmix --seeds 0..3) or a grid file")
    for key in ("t_max", "batch_envs"):
        if values.get(key) is not None and (not isinstance(values[key], int) or isinstance(values[key], bool)):
            raise UserError(f"{key} in the grid file must be an integer (got {values[key]!r})")
    variants: tuple[tuple[str, ...], ...]
    if flags.get("variants"):
        variants = tuple(parse_variant_flag(v) for v in flags["variants"])
    elif values.get("variants"):
        if not isinstance(values["variants"], list):
            raise UserError("variants in the grid file must be a list of override lists, e.g. [[], [learner.lr=1e-4]]")
        variants = tuple(_set_items(v, f"variant {i}") for i, v in enumerate(values["variants"]))
    else:
        variants = ((),)
    return GridSpec(
        tasks=parse_tasks(values["tasks"]),
        methods=parse_methods(values["methods"]),
        seeds=parse_seeds(values["seeds"]),
        t_max=values.get("t_max"),
        batch_envs=values.get("batch_envs"),
        common=_set_items(values.get("set"), "set") + tuple(flags.get("common") or ()),
        variants=variants,
        preset=str(values.get("preset") or "paper"),
    )


# --- expansion and validation ------------------------------------------------------------------------------


def expand(spec: GridSpec, runs_dir: Path) -> list[PlannedRun]:
    """Every grid point resolved and named; UserError (nothing written) for any bad one.

    Seeds are the outer loop, so seed 0 of every task, method and variant runs first and a partial
    sweep already covers the whole grid."""
    from trama_cli.learn.experiment import resolve_new_config
    from trama_cli.runs import run_dir_for

    runs: list[PlannedRun] = []
    by_path: dict[Path, PlannedRun] = {}
    for seed in spec.seeds:
        for task in spec.tasks:
            for method in spec.methods:
                for variant in spec.variants:
                    overrides = spec.common + variant
                    where = f"{task} {method} seed {seed}" + (f" variant [{' '.join(variant)}]" if variant else "")
                    try:
                        cfg = resolve_new_config(task, method, seed, spec.t_max, spec.batch_envs, list(overrides),
                                                 preset=spec.preset)
                    except UserError as err:
                        raise UserError(f"{where}: {err}") from None
                    path = run_dir_for(runs_dir, cfg)
                    if path in by_path:
                        raise UserError(
                            f"{where} and an earlier grid point both make {path}; give each variant its own "
                            "label (e.g. label=qmix-lr1e-4 among its --set items)"
                        )
                    run = PlannedRun(task, method, seed, overrides, spec.t_max, spec.batch_envs, spec.preset, cfg, path,
                                     key=str(path.relative_to(runs_dir)))
                    by_path[path] = run
                    runs.append(run)
    return runs


def preflight_all(runs: list[PlannedRun]) -> None:
    """Build the env and networks of each distinct config (seeds aside): a method x task that cannot run
    fails here, before any run starts."""
    from trama_cli.learn.experiment import preflight

    seen: set[str] = set()
    for run in runs:
        shape = json.dumps(config_to_dict(replace(run.cfg, seed=0, t_max=1)), sort_keys=True)
        if shape not in seen:
            seen.add(shape)
            preflight(run.cfg)


def first_difference(a: Any, b: Any, prefix: str = "") -> str | None:
    """The first config key (dotted) whose values differ between two config dicts, with both values."""
    for key in list(a) + [k for k in b if k not in a]:
        va, vb = a.get(key), b.get(key)
        if isinstance(va, dict) and isinstance(vb, dict):
            found = first_difference(va, vb, f"{prefix}{key}.")
            if found:
                return found
        elif va != vb:
            return f"{prefix}{key}: {va!r} on disk, {vb!r} in the grid"
    return None


def check_existing(run: PlannedRun) -> None:
    """An existing run folder joins the sweep only when its config is the grid's apart from t_max."""
    from trama_cli.runs import RunFolder

    if not run.path.exists():
        return
    on_disk = RunFolder.open(run.path).load_config()
    if replace(on_disk, t_max=run.cfg.t_max) != run.cfg:
        diff = first_difference(config_to_dict(replace(on_disk, t_max=run.cfg.t_max)), config_to_dict(run.cfg))
        raise UserError(
            f"run folder {run.path} exists with another configuration ({diff}); move it away or give the "
            "grid point another name (--set label=...)"
        )
