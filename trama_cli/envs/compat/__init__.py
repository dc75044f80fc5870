"""The simulator for other frameworks: thin wrappers over the one batched simulator, no second copy of any env
logic.

- `trama_cli.envs.compat.smacv2.StarCraft2Env(task, **kw)`: SMACv2's MultiAgentEnv API (what PyMARL, pymarl2,
  EPyMARL and SMACv2's own `StarCraftCapabilityEnvWrapper` users call), one episode per instance. Needs nothing
  beyond the base install.
- `trama_cli.envs.compat.pettingzoo.parallel_env(task, **kw)`: a PettingZoo `ParallelEnv` (extra
  `trama-cli[pettingzoo]`).
- `trama_cli.envs.compat.torchrl.SimEnv(task, batch_size=B, **kw)`: a TorchRL `EnvBase` stepping B episodes in
  one call, with BenchMARL's multi-agent keys (extra `trama-cli[torchrl]`).

Each module imports its framework on first use and says which extra to install when it is missing.
"""

from __future__ import annotations

from trama_cli.errors import UserError


def require(module: str, extra: str) -> object:
    """Import `module`, or one UserError line naming the extra that brings it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise UserError(f"{module} is not installed; install it with `pip install 'trama-cli[{extra}]'`") from None
