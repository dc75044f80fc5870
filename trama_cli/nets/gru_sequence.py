"""Unrolling a one-layer `nn.GRU` over whole sequences, by a compiled CPU kernel when one is available.

Why: the learner unrolls GRUs over [B*A, T] = [160, ~100] rows every update, and on a 2-core CPU with
little memory bandwidth ATen's GRU pays, per step, a dozen ops that each stream their operands through
memory, plus as many autograd nodes. `gru_kernel.cpp` does a forward step as one matmul plus one fused,
vectorised pass, a backward step likewise (benchmarks/train_throughput.py times both against ATen's GRU;
the README's "Measured" section has the figures). It is built on first use with torch's JIT extension
loader (g++ and ninja, once; cached under TORCH_EXTENSIONS_DIR, ~/.cache/torch_extensions by
default, one folder per Python version, torch version and SIMD level). Where it cannot be built, or the
tensors are not float32 on the CPU, `nn.GRU` runs instead: the same maths, equal up to float rounding.
On CUDA the unroll is always `nn.GRU`'s (cuDNN); the compiled kernel is the CPU path only.

`kernel`: "auto" (the compiled kernel if it builds, else ATen), "cpp" (the compiled kernel or an
error), "aten" (always `nn.GRU`).
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import sys
import sysconfig
import time
from pathlib import Path

import torch
from torch import nn

from trama_cli.errors import UserError
from trama_cli.nets import linear as matmuls
from trama_cli.nets.kernel_names import GRU_KERNELS

_SOURCE = Path(__file__).with_name("gru_kernel.cpp")
STALE_LOCK_S = 600.0  # far longer than any build: a lock this old was left by a killed process
# By torch's CPU capability: the widest vector set the CPU has (AVX-512 builds measured faster than AVX2 ones).
SIMD_FLAGS = {
    "AVX2": ["-mavx2", "-mfma"],
    "AVX512": ["-mavx512f", "-mavx512dq", "-mavx512vl", "-mavx512bw", "-mfma", "-mprefer-vector-width=512"],
}
_state: dict[str, object] = {}  # "ok": bool once a build was tried; "error": why it failed
log = logging.getLogger(__name__)


def _build() -> bool:
    """Compile and load the kernel once per process; False (and the reason in _state) when it cannot."""
    if "ok" in _state:
        return bool(_state["ok"])
    try:
        from torch.utils import cpp_extension

        # ninja from this environment's scripts dir is found even when the venv is not activated.
        scripts = sysconfig.get_path("scripts")
        if scripts and scripts not in os.environ.get("PATH", "").split(os.pathsep):
            os.environ["PATH"] = scripts + os.pathsep + os.environ.get("PATH", "")
        # -ffast-math lets gcc vectorise exp/tanh through glibc's libmvec, at the widest SIMD torch found here.
        simd = torch.backends.cpu.get_cpu_capability()
        build = _build_dir(build_root(), simd)
        cpp_extension.load(
            name="trama_gru_kernel",
            sources=[str(_SOURCE)],
            build_directory=str(build),
            extra_cflags=["-O3", "-ffast-math", *SIMD_FLAGS.get(simd, [])],
            extra_ldflags=["-lmvec", "-lm"],
            is_python_module=False,
            verbose=False,
        )
        _state["ok"] = True
    except Exception as exc:  # a missing compiler or ninja: fall back to ATen, say why once
        _state["ok"] = False
        _state["error"] = f"{type(exc).__name__}: {str(exc).strip().splitlines()[-1] if str(exc).strip() else ''}"
        log.warning("the compiled GRU kernel is unavailable (%s); using torch's GRU", _state["error"])
    return bool(_state["ok"])


def build_root() -> str:
    """Where kernel builds are cached: TORCH_EXTENSIONS_DIR when set (as torch's own loader does; its
    get_default_build_root ignores it), else torch's per-user cache folder."""
    from torch.utils import cpp_extension

    return os.environ.get("TORCH_EXTENSIONS_DIR") or cpp_extension.get_default_build_root()


def _build_dir(root: str, simd: str) -> Path:
    """One build folder per Python and torch version (the binary links against torch's ABI), SIMD level (a
    cache shared by machines with different CPUs must not hand an AVX-512 binary to one without) and kernel source. A lock left
    by a build that was killed would make every later run wait forever (torch's loader waits for it to go), so
    a lock older than any real build is removed."""
    # By source: checkouts with different kernels (a benchmark's reference worktree) keep one build each
    # instead of rebuilding over one another at every switch.
    source = hashlib.sha256(_SOURCE.read_bytes()).hexdigest()[:10]
    tag = f"py{sys.version_info.major}{sys.version_info.minor}_torch{torch.__version__.replace('+', '_')}_{simd.lower()}_{source}"
    build = Path(root) / f"trama_gru_kernel_{tag}"
    build.mkdir(parents=True, exist_ok=True)
    lock = build / "lock"
    with contextlib.suppress(FileNotFoundError):
        if time.time() - lock.stat().st_mtime > STALE_LOCK_S:
            lock.unlink()
    return build


def kernel_available() -> bool:
    return _build()


class _GRUSequence(torch.autograd.Function):
    @staticmethod
    def forward(ctx, gi, h0, w_hh, b_ih, b_hh, active):  # noqa: ANN001, ANN205
        hs, saved = torch.ops.trama_gru.forward(gi, h0, w_hh, b_ih, b_hh, True, active)
        ctx.save_for_backward(hs, saved, w_hh, active)
        return hs

    @staticmethod
    def backward(ctx, d_hs):  # noqa: ANN001, ANN205
        hs, saved, w_hh, active = ctx.saved_tensors
        d_gi, d_h0, d_w_hh, d_b_ih, d_b_hh = torch.ops.trama_gru.backward(d_hs, hs, saved, w_hh, active)
        return d_gi, d_h0, d_w_hh, d_b_ih, d_b_hh, None


def onednn_min_rows(w_hh: torch.Tensor) -> int:
    """From how many rows a GRU step's hidden product goes to oneDNN (nets/linear.py's MIN_MACS, its backend):
    0 = never."""
    if matmuls.current() != "onednn":
        return 0
    return max(1, -(-matmuls.MIN_MACS // w_hh.numel()))


class _GRUPacked(torch.autograd.Function):
    """`min_rows`: `onednn_min_rows` (0: every product on MKL)."""

    @staticmethod
    def forward(ctx, gi, h0, w_hh, b_ih, b_hh, active, min_rows):  # noqa: ANN001, ANN205
        hs, saved = torch.ops.trama_gru.forward_packed(gi, h0, w_hh, b_ih, b_hh, True, active, min_rows)
        ctx.save_for_backward(hs, h0, saved, w_hh, active)
        ctx.min_rows = min_rows
        return hs

    @staticmethod
    def backward(ctx, d_hs):  # noqa: ANN001, ANN205
        hs, h0, saved, w_hh, active = ctx.saved_tensors
        onednn_rows = matmuls.padded_rows(hs.shape[0]) if ctx.min_rows else 0
        d_gi, d_h0, d_w_hh, d_b_ih, d_b_hh = torch.ops.trama_gru.backward_packed(
            d_hs, hs, h0, saved, w_hh, active, onednn_rows, ctx.min_rows
        )
        return d_gi, d_h0, d_w_hh, d_b_ih, d_b_hh, None, None


def resolved_kernel(kernel: str) -> str:
    """What a float32 CPU unroll under `kernel` runs: "cpp" or "aten" (builds the kernel now unless "aten")."""
    if kernel not in GRU_KERNELS:
        raise UserError(f"unknown GRU kernel {kernel!r}; choose one of: {', '.join(GRU_KERNELS)}")
    if kernel == "aten":
        return "aten"
    if _build():
        return "cpp"
    if kernel == "cpp":
        raise UserError(f"the compiled GRU kernel could not be built ({_state['error']}); use learner.gru_kernel=aten")
    return "aten"


def resolved_kernel_on(kernel: str, device: str | torch.device) -> str:
    """What the learner's unrolls under `kernel` run on `device`: on the CPU as `resolved_kernel`; on a GPU
    torch's GRU ("aten", cuDNN on CUDA), since the compiled kernel is CPU code ("cpp" there is a UserError)."""
    if torch.device(device).type == "cpu":
        return resolved_kernel(kernel)
    if kernel not in GRU_KERNELS:
        raise UserError(f"unknown GRU kernel {kernel!r}; choose one of: {', '.join(GRU_KERNELS)}")
    if kernel == "cpp":
        raise UserError(f"learner.gru_kernel=cpp runs on the CPU only; use learner.gru_kernel=auto on {device}")
    return "aten"


def _use_kernel(rnn: nn.GRU, x: torch.Tensor, kernel: str) -> bool:
    eligible = x.device.type == "cpu" and x.dtype == torch.float32 and rnn.weight_hh_l0.dtype == torch.float32
    if kernel == "cpp" and not eligible:
        raise UserError("the compiled GRU kernel runs float32 on the CPU only; use learner.gru_kernel=aten")
    if kernel == "auto" and not eligible:
        return False
    return resolved_kernel(kernel) == "cpp"


def active_rows(steps: torch.Tensor, t: int) -> torch.Tensor:
    """steps [N] long (how many leading time steps of each row matter) -> [T] long: at each step, the number
    of leading rows that covers every row still inside its steps. Non-increasing; with rows sorted longest
    first, exactly the rows still running."""
    n = steps.shape[0]
    running = steps[None, :] > torch.arange(t, device=steps.device)[:, None]  # [T, N]
    if n == 0:
        return steps.new_zeros(t)
    return (running * torch.arange(1, n + 1, device=steps.device)).amax(dim=1)


class SlotPacking:
    """The slots of a time-major [T, N] grid that an unroll computes: at step t the first `active[t]` rows
    (`active_rows`), in time-major order, P of them. Layers that act slot by slot (an agent's fc1 before the
    GRU, its output layer after) then run on [P, .] rows instead of [T * N, .]: with episodes sorted longest
    first, the learner's batches are about a quarter padding, which these layers would otherwise compute.

    `time_major` [P]: flat indices into T * N; `batch_major(a)` the same slots in a [N / a, T, a] layout
    (episode, step, agent: how inputs are stored), so inputs are gathered once, never transposed whole."""

    def __init__(self, steps: torch.Tensor, t: int, agents: int = 1) -> None:
        n = steps.shape[0]
        self.t, self.n, self.agents = t, n, agents
        self.active = active_rows(steps.long().cpu(), t)  # [T]
        inside = torch.arange(n, device="cpu")[None, :] < self.active[:, None]  # [T, N]: a prefix of rows at each step
        self.time_major = inside.reshape(-1).nonzero().squeeze(1).to(steps.device)  # [P]
        self.steps = steps.long().cpu().clamp(max=t)
        offsets = torch.cat([self.active.new_zeros(1), self.active.cumsum(0)[:-1]])  # [T]: step t's first packed row
        self.last = offsets[(self.steps - 1).clamp(min=0)] + torch.arange(n, device="cpu")  # [N]: each row's last packed slot
        self._gather = self.batch_major(agents)  # what `take` reads: built once, used by every layer's input

    @classmethod
    def episodes(cls, steps: torch.Tensor, t: int, agents: int) -> SlotPacking:
        """The slots of B episodes x `agents` rows each (row = episode * agents + agent), `steps` [B] per episode."""
        return cls(steps.repeat_interleave(agents), t, agents)

    def batch_major(self, agents: int) -> torch.Tensor:
        """[P] flat indices into a [N / agents, T, agents] layout of the same slots."""
        step, row = self.time_major // self.n, self.time_major % self.n
        return ((row // agents) * self.t + step) * agents + row % agents

    def take(self, x: torch.Tensor) -> torch.Tensor:
        """Episode-major x [B, T, A, ...] (as `episodes` counts them) -> its packed slots [P, ...]."""
        b, t, a = x.shape[:3]
        index = self._gather if a == self.agents else self.batch_major(a)
        return x.reshape(b * t * a, *x.shape[3:]).index_select(0, index)

    def put(self, packed: torch.Tensor) -> torch.Tensor:
        """[P, F] -> episode-major [B, T, A, F], zero at the slots not computed."""
        return self.unpack(packed).view(self.t, self.n // self.agents, self.agents, -1).transpose(0, 1)

    def final_state(self, packed: torch.Tensor, h0: torch.Tensor) -> torch.Tensor:
        """Each row's state after its own steps, from the packed outputs [P, H] (h0 [N, H] for a row of no steps)."""
        if packed.shape[0] == 0:
            return h0
        ran = (self.steps > 0).to(packed.device)[:, None]
        return torch.where(ran, packed.index_select(0, self.last.clamp(max=packed.shape[0] - 1).to(packed.device)), h0)

    def unpack(self, packed: torch.Tensor) -> torch.Tensor:
        """[P, F] -> [T, N, F], zero at the slots not computed (so no stale value reaches a masked sum)."""
        full = packed.new_zeros(self.t * self.n, packed.shape[-1])
        return full.index_copy(0, self.time_major, packed).view(self.t, self.n, -1)

    def pack(self, full: torch.Tensor) -> torch.Tensor:
        """[T, N, F] -> [P, F]."""
        return full.reshape(self.t * self.n, -1).index_select(0, self.time_major)


def gru_unroll_packed(
    rnn: nn.GRU, x: torch.Tensor, h0: torch.Tensor, packing: SlotPacking, kernel: str = "auto"
) -> torch.Tensor:
    """`gru_unroll` on packed inputs x [P, I] (the slots of `packing`) -> packed outputs [P, H]. The compiled
    kernel (its packed variant) reads and writes only those P rows, step after step; ATen's GRU gets them
    scattered onto a zero grid."""
    if not _use_kernel(rnn, x, kernel):
        out, _ = gru_unroll(rnn, packing.unpack(x), h0, "aten")
        return packing.pack(out)
    gi = matmuls.linear(x, rnn.weight_ih_l0)  # [P, 3H]
    params = (rnn.weight_hh_l0, rnn.bias_ih_l0, rnn.bias_hh_l0)
    min_rows = onednn_min_rows(rnn.weight_hh_l0)
    if torch.is_grad_enabled() and any(t.requires_grad for t in (gi, h0, *params)):
        return _GRUPacked.apply(gi, h0.contiguous(), *params, packing.active, min_rows)
    hs, _ = torch.ops.trama_gru.forward_packed(gi, h0.contiguous(), *params, False, packing.active, min_rows)
    return hs


def gru_unroll(
    rnn: nn.GRU, x: torch.Tensor, h0: torch.Tensor, kernel: str = "auto", steps: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """The one-layer `rnn`'s cell over time-major x [T, N, I] from h0 [N, H] -> (out [T, N, H], h_T [N, H]).

    Time-major whatever rnn.batch_first says (only its weights are used): callers build [T, N, .] rows
    directly, and the kernel's outputs come back contiguous, with no layout round trip.
    `steps` [N] (optional): how many leading time steps of each row are needed (an episode's, not its
    padding). Outputs past a row's steps, and its h_T, are then unspecified; the needed outputs and every
    gradient of a loss on them are unchanged. The compiled kernel computes at each step only the leading
    rows up to the last one still needed, so rows sorted longest first skip all the padding."""
    if rnn.num_layers != 1 or rnn.bidirectional or not rnn.bias:
        raise ValueError("gru_unroll supports one-layer, unidirectional GRUs with biases")
    weights = (rnn.weight_ih_l0, rnn.weight_hh_l0, rnn.bias_ih_l0, rnn.bias_hh_l0)
    if not _use_kernel(rnn, x, kernel):
        out, h_t = torch.gru(x, h0[None], weights, True, 1, 0.0, rnn.training, False, False)
        return out, h_t[0]
    # [T, N, 3H]: all input projections in one matmul; the kernel adds their bias (no bias-filled output first).
    gi = matmuls.linear(x, rnn.weight_ih_l0)
    active = torch.empty(0, dtype=torch.long) if steps is None else active_rows(steps.long().cpu(), x.shape[0])
    params = (rnn.weight_hh_l0, rnn.bias_ih_l0, rnn.bias_hh_l0)
    if torch.is_grad_enabled() and any(t.requires_grad for t in (gi, h0, *params)):
        hs = _GRUSequence.apply(gi, h0.contiguous(), *params, active)
    else:
        hs, _ = torch.ops.trama_gru.forward(gi, h0.contiguous(), *params, False, active)
    return hs[1:], hs[-1]


if __name__ == "__main__":  # `python -m trama_cli.nets.gru_sequence`: build the kernel ahead of a run
    ok = kernel_available()
    print("compiled GRU kernel:", "ready" if ok else f"unavailable ({_state['error']})")
    sys.exit(0 if ok else 1)
