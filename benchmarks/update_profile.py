"""Where one learner update's time goes, and how far below it the matrix products alone would be.

Profiles a method's updates (torch.profiler, self CPU time per op) on batches of 32 sampled from 128 real
surcomb4 episodes (random actions, as bench_padding_real in train_throughput.py), one thread, and groups the
ops: matrix products (aten::mm, addmm, bmm and oneDNN's mkldnn::_linear_pointwise, nets/linear.py: their
FLOPs from the recorded shapes, so their achieved GFLOP/s),
attention (scaled_dot_product_*: UPDeT's), the GRU kernel's own passes (trama_gru::*), and everything else.
`gemm_floor` = update time / matrix-product time: the most any change can gain that keeps the same products
at the same speed (fewer FLOPs, or faster GEMMs, are the only ways past it).

    .venv/bin/python benchmarks/update_profile.py [--methods qplex,trama,updet] [--updates 8] [--cpu-matmul auto]
    .venv/bin/python benchmarks/update_profile.py --compare-matmuls [--rounds 6]

`--compare-matmuls`: no profiler; per method, updates alternate between learner.cpu_matmul=aten and =onednn
round by round (the same 8 fresh batches for both in a round, the order swapped every round, one process),
and the median update time of each and their ratio are printed.

Prints CSV: benchmark,case,metric,value,unit
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Iterable, Sequence

import torch

GEMMS = ("aten::mm", "aten::addmm", "aten::bmm", "mkldnn::_linear_pointwise")
GROUPS = ("matmul", "attention", "gru_kernel", "other")


def gemm_flops(name: str, shapes: Sequence[Sequence[int]]) -> int:
    """FLOPs (2 per multiply-add) of one mm / addmm / bmm call from its recorded input shapes; 0 otherwise."""
    try:
        if name == "aten::mm":
            (m, k), (_, n) = shapes[0], shapes[1]
            return 2 * m * k * n
        if name == "aten::addmm":  # (bias, a, b)
            (m, k), (_, n) = shapes[1], shapes[2]
            return 2 * m * k * n
        if name == "aten::bmm":
            (b, m, k), (_, _, n) = shapes[0], shapes[1]
            return 2 * b * m * k * n
        if name == "mkldnn::_linear_pointwise":  # (x [M, K], weight [N, K], bias, ...)
            (m, k), (n, _) = shapes[0], shapes[1]
            return 2 * m * k * n
    except (ValueError, IndexError):
        return 0
    return 0


def group_of(name: str) -> str:
    if name in GEMMS:
        return "matmul"
    if "scaled_dot_product" in name:
        return "attention"
    if name.startswith("trama_gru::"):
        return "gru_kernel"
    return "other"


def shares(events: Iterable[tuple[str, float, int, Sequence[Sequence[int]]]]) -> tuple[dict[str, float], float]:
    """events: (op name, self CPU microseconds, calls, input shapes) per (op, shape) row of a profile.
    -> ({group: microseconds}, matrix-product FLOPs)."""
    us = dict.fromkeys(GROUPS, 0.0)
    flops = 0
    for name, self_us, calls, shapes in events:
        us[group_of(name)] += self_us
        flops += calls * gemm_flops(name, shapes)
    return us, float(flops)


def filled_components(method: str, cpu_matmul: str = "auto", rollouts: int = 4):
    """A surcomb4 run's components with `rollouts` x 32 random-action episodes in the buffer."""
    from trama_cli.learn.build import build, default_env_factory
    from trama_cli.learn.experiment import resolve_new_config
    from trama_cli.learn.runner import run_episodes

    overrides = [f"learner.cpu_matmul={cpu_matmul}"]
    c = build(resolve_new_config("surcomb4", method, 0, 1_000_000, 32, overrides), default_env_factory("sim", "cpu"))
    for _ in range(rollouts):
        episodes, _ = run_episodes(c.env, c.agent, c.method, epsilon=1.0, test=False, generator=c.explore_gen)
        c.buffer.insert(episodes)
    return c


def profile_method(method: str, updates: int, cpu_matmul: str = "auto") -> None:
    from torch.profiler import ProfilerActivity, profile

    c = filled_components(method, cpu_matmul)
    batches = [c.buffer.sample(32, c.sample_gen) for _ in range(updates)]
    c.learner.update(batches[0])  # warm-up: first-call allocations, the GRU kernel's load
    wall = []
    for b in batches:
        t0 = time.perf_counter()
        c.learner.update(b)
        wall.append(time.perf_counter() - t0)
    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        for b in batches:
            c.learner.update(b)
    events = [(e.key, e.self_cpu_time_total, e.count, e.input_shapes) for e in prof.key_averages(group_by_input_shape=True)]
    us, flops = shares(events)
    total = sum(us.values())
    case = f"update_{method}_surcomb4_b32"
    row(case, "ms_per_update", 1000 * statistics.median(wall), "ms")
    for group in GROUPS:
        row(case, f"share_{group}", us[group] / total, "fraction")
    if us["matmul"] > 0:
        row(case, "matmul_gflop_per_s", flops / us["matmul"] / 1e3, "GFLOP/s")
        row(case, "gemm_floor", total / us["matmul"], "x")


def compare_matmuls(method: str, rounds: int, updates: int = 8) -> dict[str, float]:
    """Median ms per update under cpu_matmul=aten and =onednn, alternated in this process (module docstring)."""
    from trama_cli.nets import linear

    c = filled_components(method, "aten", rollouts=6)
    times: dict[str, list[float]] = {"aten": [], "onednn": []}
    for r in range(rounds + 1):  # round 0 warms both up (oneDNN builds its kernels), untimed
        batches = [c.buffer.sample(32, c.sample_gen) for _ in range(updates)]
        for backend in ("aten", "onednn") if r % 2 else ("onednn", "aten"):
            linear.use(backend)
            for b in batches:
                t0 = time.perf_counter()
                c.learner.update(b)
                if r:
                    times[backend].append(time.perf_counter() - t0)
    medians = {k: 1000 * statistics.median(v) for k, v in times.items()}
    case = f"update_{method}_surcomb4_b32"
    row(case, "ms_per_update_aten", medians["aten"], "ms")
    row(case, "ms_per_update_onednn", medians["onednn"], "ms")
    row(case, "onednn_speedup", medians["aten"] / medians["onednn"], "x")
    return medians


def row(case: str, metric: str, value: float, unit: str) -> None:
    print(f"update_profile,{case},{metric},{value:.4g},{unit}", flush=True)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--methods", default="qplex,trama")
    parser.add_argument("--updates", type=int, default=8)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--cpu-matmul", default="auto", help="learner.cpu_matmul for the profile: auto, onednn, aten")
    parser.add_argument("--compare-matmuls", action="store_true", help="time aten against onednn instead")
    parser.add_argument("--rounds", type=int, default=6, help="--compare-matmuls: timed rounds")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    print("benchmark,case,metric,value,unit")
    for method in (m.strip() for m in args.methods.split(",") if m.strip()):
        if args.compare_matmuls:
            compare_matmuls(method, args.rounds)
        else:
            profile_method(method, args.updates, args.cpu_matmul)


if __name__ == "__main__":
    main()
