"""The simulator's compiled step and reset, built ahead of time and kept on disk.

torch.compile traces and compiles the step again in every process (~5 s with inductor's cache warm), which is
most of what a short training run saves by compiling. Here a graph is exported once (torch.export) and built
by AOTInductor into a package in the cache folder (TRAMA_SIM_CACHE, default ~/.cache/trama/sim-graphs); a later
process with the same code, task, B and torch loads it in a few tens of milliseconds. The kernels are
inductor's, as torch.compile's are, so the episodes stay the eager ones bit for bit (tests/envs).

A graph is a function of the env (env.py `advance` or `renew`). To export it, every tensor the env holds (its
own tensor attributes and the tensor fields of its dataclasses: the state, the unit stats, the read-outs) is
passed in, and the same slots are read out after the call and written back into the env. Everything that is
not a tensor (the task, B, the tick flags, the layout's sizes) is a constant of the graph, so it is part of the
package's name: `package_key` hashes it with the simulator's source files and torch's version.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import os
import platform
import sys
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import torch

CACHE_ENV = "TRAMA_SIM_CACHE"
MAX_PACKAGES = 64  # the cache keeps the most recently used (~4 MB each); every code version adds its own
Slot = tuple[str, str | None]  # (env attribute, dataclass field or None for a tensor attribute)
# the source that shapes a graph: the simulator, the envs' shared code, the tasks and unit types
_SOURCES = ("envs/sim/*.py", "envs/*.py", "tasks.py", "task_defaults.py", "unit_types.py")


def cache_dir() -> Path:
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV]).expanduser()
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "trama" / "sim-graphs"


def held_slots(env: object) -> list[Slot]:
    """Every tensor the env holds, in attribute order: its tensor attributes and its dataclasses' tensor fields."""
    slots: list[Slot] = []
    for name, value in vars(env).items():
        if isinstance(value, torch.Tensor):
            slots.append((name, None))
        elif dataclasses.is_dataclass(value) and not isinstance(value, type):
            slots += [(name, f.name) for f in dataclasses.fields(value) if isinstance(getattr(value, f.name), torch.Tensor)]
    return slots


def read_slots(env: object, slots: list[Slot]) -> list[torch.Tensor]:
    return [getattr(env, a) if f is None else getattr(getattr(env, a), f) for a, f in slots]


def write_slots(env: object, slots: list[Slot], tensors: list[torch.Tensor]) -> None:
    """Put `tensors` into the env's slots; a dataclass is replaced by a copy holding them (as the eager step
    makes new records), never changed in place, so nothing else that holds the old one sees the change."""
    copies: dict[str, Any] = {}
    for (a, f), t in zip(slots, tensors, strict=True):
        if f is None:
            setattr(env, a, t)
            continue
        if a not in copies:
            copies[a] = copy.copy(getattr(env, a))
        object.__setattr__(copies[a], f, t)  # frozen dataclasses too
    for a, record in copies.items():
        setattr(env, a, record)


def _tensor_args(args: tuple) -> list[torch.Tensor]:
    """The tensors among a graph's arguments: tensors, tuples of them, dataclasses' tensor fields; other
    arguments (a generator the graph does not draw from) are constants."""
    out: list[torch.Tensor] = []
    for arg in args:
        if isinstance(arg, torch.Tensor):
            out.append(arg)
        elif isinstance(arg, tuple):
            out += [t for t in arg if isinstance(t, torch.Tensor)]
        elif dataclasses.is_dataclass(arg) and not isinstance(arg, type):
            out += [getattr(arg, f.name) for f in dataclasses.fields(arg) if isinstance(getattr(arg, f.name), torch.Tensor)]
    return out


def _with_tensors(args: tuple, tensors: list[torch.Tensor]) -> tuple:
    """`args` with its tensors replaced, in `_tensor_args`'s order."""
    it = iter(tensors)
    out = []
    for arg in args:
        if isinstance(arg, torch.Tensor):
            out.append(next(it))
        elif isinstance(arg, tuple):
            out.append(tuple(next(it) if isinstance(t, torch.Tensor) else t for t in arg))
        elif dataclasses.is_dataclass(arg) and not isinstance(arg, type):
            fresh = copy.copy(arg)
            for f in dataclasses.fields(arg):
                if isinstance(getattr(arg, f.name), torch.Tensor):
                    object.__setattr__(fresh, f.name, next(it))
            out.append(fresh)
        else:
            out.append(arg)
    return tuple(out)


class _Pure(torch.nn.Module):
    """graph(env, *args) as a function of tensors: (held, arg tensors) -> (graph's result, held after)."""

    def __init__(self, env: object, graph: Callable[..., Any], slots: list[Slot], args: tuple) -> None:
        super().__init__()
        self.env, self.graph, self.slots, self.args = env, graph, slots, args

    def forward(self, held: list[torch.Tensor], arg_tensors: list[torch.Tensor]) -> tuple[Any, list[torch.Tensor]]:
        proxy = copy.copy(self.env)
        write_slots(proxy, self.slots, held)
        result = self.graph(proxy, *_with_tensors(self.args, arg_tensors))
        return result, read_slots(proxy, self.slots)


def _stable(value: object) -> str:
    """A description of a constant that is the same in every process (no set order, no object address)."""
    if isinstance(value, torch.Tensor):
        return f"tensor{tuple(value.shape)}:{value.dtype}:{value.device.type}"
    if isinstance(value, (set, frozenset)):
        return "{" + ",".join(sorted(_stable(v) for v in value)) + "}"
    if isinstance(value, dict):
        return "{" + ",".join(f"{_stable(k)}:{_stable(v)}" for k, v in sorted(value.items(), key=lambda kv: str(kv[0]))) + "}"
    if isinstance(value, (tuple, list)):
        return "(" + ",".join(_stable(v) for v in value) + ")"
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return type(value).__name__ + _stable({f.name: getattr(value, f.name) for f in dataclasses.fields(value)})
    if isinstance(value, (torch.Generator, Callable)) or " at 0x" in repr(value):
        return type(value).__name__
    return repr(value)


def _source_files() -> Iterator[Path]:
    root = Path(__file__).resolve().parents[2]
    for pattern in _SOURCES:
        yield from sorted(root.glob(pattern))


def package_key(env: object, name: str, args: tuple) -> str:
    """The package's name: a hash of everything the graph bakes in or is shaped by."""
    h = hashlib.sha256()
    # the CPU's vector ISA too: the kernels are built for it (an AVX-512 build would not run on an AVX2 core of a
    # machine that shares this home folder)
    isa = torch.backends.cpu.get_cpu_capability()
    for part in (name, torch.__version__, sys.version, platform.machine(), isa, _stable(args)):
        h.update(part.encode() + b"\0")
    for attr, value in vars(env).items():
        h.update(f"{attr}={_stable(value)}".encode() + b"\0")
    for path in _source_files():
        h.update(path.name.encode() + path.read_bytes())
    return h.hexdigest()[:24]


def package_path(env: object, name: str, args: tuple) -> Path:
    return cache_dir() / f"{name}-{package_key(env, name, args)}.pt2"


def build(env: object, graph: Callable[..., Any], name: str, args: tuple, path: Path) -> None:
    """Export graph(env, *args) and build it into the package at `path` (written whole, then moved in place, so
    a process that stops half way, or two that build at once, never leave a broken package)."""
    import torch._inductor.config as inductor_config

    inductor_config.compile_threads = 1
    slots = held_slots(env)
    # export's and AOTInductor's deprecation notices are torch's business, not a training run's stderr
    with torch.inference_mode(False), torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # inference tensors (an env stepped under inference mode) cannot be traced: trace on copies
        # (the built kernels take every input contiguous, as `Loaded` passes them: a view, the env's distance
        # block, would otherwise be read with the wrong strides)
        held = [t.clone(memory_format=torch.contiguous_format) for t in read_slots(env, slots)]
        arg_tensors = [t.clone(memory_format=torch.contiguous_format) for t in _tensor_args(args)]
        exported = torch.export.export(_Pure(env, graph, slots, args), (held, arg_tensors), strict=False)
        if exported.graph_signature.user_inputs_to_mutate:  # the env's tensors are shared: a graph must not write them
            raise RuntimeError(f"the {name} graph writes into its inputs "
                               f"({sorted(exported.graph_signature.user_inputs_to_mutate.values())[:3]})")
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_name(f".part-{os.getpid()}-{path.name}")
        try:
            torch._inductor.aoti_compile_and_package(exported, package_path=str(partial))
            os.replace(partial, path)
        finally:
            partial.unlink(missing_ok=True)
    prune(path.parent)


def prune(folder: Path, keep: int = MAX_PACKAGES) -> None:
    """Delete all but the `keep` most recently used packages (a load marks a package used)."""
    packages = sorted(folder.glob("*.pt2"), key=lambda p: p.stat().st_mtime)
    for old in packages[: max(len(packages) - keep, 0)]:
        old.unlink(missing_ok=True)


class Loaded:
    """A built graph, called like the graph itself: (env, *args) -> its result, the env's slots updated.

    It calls AOTInductor's package loader directly: torch's wrapper re-reads the call's tree structure from
    JSON at every call (~0.1 ms, a fifth of a compiled step at B = 8) and imports inductor (~1 s) to load."""

    def __init__(self, path: Path, slots: list[Slot]) -> None:
        from torch.utils import _pytree as pytree

        self.loader = torch._C._aoti.AOTIModelPackageLoader(str(path), "model", False, 1, -1)
        os.utime(path)  # used: `prune` keeps it
        self.out_spec = pytree.treespec_loads(self.loader.get_call_spec()[1])
        self.unflatten = pytree.tree_unflatten
        self.slots = slots

    def __call__(self, env: object, *args: object) -> Any:
        # inputs in the exported call's order: the held tensors, then the arguments' (contiguous, see `build`)
        flat = [t.contiguous() for t in read_slots(env, self.slots)]
        flat += [t.contiguous() for t in _tensor_args(args)]
        result, held = self.unflatten(self.loader.boxed_run(flat), self.out_spec)
        write_slots(env, self.slots, held)
        return result
