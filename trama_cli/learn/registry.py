"""Build the method a config names, from the one list of methods (trama_cli/methods/__init__.py).

The list is data: each method's class is imported here on first use, so no module imports every method and a
method added in its own module (or by a plugin) needs no line here.
"""

from __future__ import annotations

import torch

from trama_cli.config import Config
from trama_cli.errors import UserError
from trama_cli.learn.methods import EnvSpec, Method
from trama_cli.methods import method_class, method_names


def check_method(name: str) -> None:
    if name not in method_names():
        raise UserError(f"unknown method {name!r}; choose one of: {', '.join(method_names())}")


def build_method(cfg: Config, spec: EnvSpec, generator: torch.Generator) -> Method:
    check_method(cfg.method)
    cls = method_class(cfg.method)
    if not (isinstance(cls, type) and issubclass(cls, Method)):
        raise UserError(f"method {cfg.method!r} names {cls!r}, which is not a trama_cli.learn.methods.Method")
    return cls(cfg, spec, generator)
