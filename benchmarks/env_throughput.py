"""Env-steps/s of the embedded simulator on surcomb4 under uniformly random available actions.

Every step computes obs, state and avail (training needs all three) and resets finished envs.
Each batch size runs in a fresh subprocess so that its peak memory is its own: the peak-memory
row is that process's maximum resident set size (resource.getrusage ru_maxrss), which includes
the Python interpreter and torch itself (~0.23 GiB before any env exists). env_steps_per_cpu_s
divides by the process's CPU time instead of wall time (with --threads 1 the two agree on an idle
machine; on a shared one the wall-clock number drops, the CPU one much less).

    .venv/bin/python benchmarks/env_throughput.py [--batches 1,8,64,512,4096] [--threads 1] [--seconds 5] [--device cuda]
    .venv/bin/python benchmarks/env_throughput.py --wrappers     # + the framework wrappers beside the native env
    .venv/bin/python benchmarks/env_throughput.py --compile off,ticks,step --batches 8,64   # eager vs compiled

--compile: what the simulator compiles (trama_cli/envs/sim/compiled_ticks.py: off, the default; ticks; the
whole step); several run in alternating child processes, with their ratios to off and the compile time.

--wrappers adds, each beside the native env at the same B in the same run (trama_cli/envs/compat/): the
SMACv2-API class and the PettingZoo env at B = 1 (one episode per instance, as those frameworks use them;
each step also reads obs, state and avail as PyMARL's runner does), and the TorchRL env at B = 8, 512 and 4096
(random legal actions from its masked action spec, auto-reset through `step_and_maybe_reset`).

With --threads 2 on cores that other processes also use, every parallelised op waits for the
second thread to be scheduled, and throughput collapses (measured: B=512 from ~36k to ~2k env-steps/s
at load 4.8 on the 2-core machine); on idle cores 2 threads help at B >= 512.

Prints CSV: benchmark,case,metric,value,unit
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time


def measure(batch: int, threads: int, seconds: float, task: str, device: str) -> dict[str, float]:
    import torch

    from trama_cli.envs import make_env
    from trama_cli.envs.policies import random_actions

    torch.set_num_threads(threads)
    with torch.inference_mode():
        env = make_env(task, batch, seed=0, device=device)
        gen = torch.Generator(device=env.device).manual_seed(1)

        reset_s = [0.0]

        def one_step() -> bool:
            res = env.step(random_actions(env.avail_actions(), gen))
            env.obs(), env.state()
            if bool(res.terminated.any()):
                began = time.perf_counter()
                env.reset(res.terminated)
                reset_s[0] += time.perf_counter() - began
                return True
            return False

        # warm-up, past the first partial reset: a compiled step and reset are each compiled by then
        warm, resets = 0, 0
        while warm < 5 or (resets == 0 and warm < 1000):
            resets += one_step()
            warm += 1
        steps, resets, reset_s[0] = 0, 0, 0.0
        start, cpu_start = time.perf_counter(), time.process_time()
        while time.perf_counter() - start < seconds or steps < 10:
            resets += one_step()
            steps += 1
        if device != "cpu":
            torch.cuda.synchronize()
        elapsed = time.perf_counter() - start
        cpu = time.process_time() - cpu_start
    peak_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    from trama_cli.envs.sim import compiled_ticks

    return {"env_steps_per_s": steps * batch / elapsed, "ms_per_batched_step": 1000 * elapsed / steps,
            "env_steps_per_cpu_s": steps * batch / cpu, "ms_per_reset": 1000 * reset_s[0] / max(resets, 1),
            "resets_per_step": resets / steps,
            "peak_rss_mib": peak_kib / 1024, "compiled": float(getattr(env, "compiled_mode", "off") != "off"),
            "compile_s": compiled_ticks.compile_seconds}


WRAPPER_BATCHES = {"smacv2": (1,), "pettingzoo": (1,), "torchrl": (8, 512, 4096)}


def measure_wrapper(kind: str, batch: int, threads: int, seconds: float, task: str) -> dict[str, float]:
    import numpy as np
    import torch

    torch.set_num_threads(threads)
    rng = np.random.default_rng(1)
    if kind == "smacv2":
        from trama_cli.envs.compat.smacv2 import StarCraft2Env

        env = StarCraft2Env(task, seed=0)
        env.reset()

        def one_step() -> None:
            env.get_obs(), env.get_state()
            avail = env.get_avail_actions()
            _, terminated, _ = env.step([int(rng.choice(np.flatnonzero(a))) for a in avail])
            if terminated:
                env.reset()
    elif kind == "pettingzoo":
        from trama_cli.envs.compat.pettingzoo import parallel_env

        env = parallel_env(task, seed=0)
        state = {"obs": env.reset()[0]}

        def one_step() -> None:
            acts = {a: int(rng.choice(np.flatnonzero(o["action_mask"]))) for a, o in state["obs"].items()}
            state["obs"] = env.step(acts)[0]
            env.state()
            if not env.agents:
                state["obs"] = env.reset()[0]
    else:
        from trama_cli.envs.compat.torchrl import SimEnv

        env = SimEnv(task, batch_size=batch, seed=0)
        state = {"td": env.reset()}

        def one_step() -> None:
            td = env.rand_action(state["td"])
            _, state["td"] = env.step_and_maybe_reset(td)

    with torch.inference_mode():
        for _ in range(5):
            one_step()
        steps, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds or steps < 10:
            one_step()
            steps += 1
        elapsed = time.perf_counter() - start
    return {"env_steps_per_s": steps * batch / elapsed, "ms_per_batched_step": 1000 * elapsed / steps}


def child_json(cmd: list[str]) -> dict[str, float]:
    return json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.strip().splitlines()[-1])


COMPILE_ENV = "TRAMA_SIM_COMPILE"


def compare_modes(args: argparse.Namespace, modes: list[str]) -> None:
    """The simulator eager and compiled (trama_cli/envs/sim/compiled_ticks.py modes) at each B, in alternating
    child processes (so machine load hits all alike): median env-steps/s of each, the ratio to eager ("off"),
    and the compile time the compiled children paid."""
    import statistics

    for b in (int(x) for x in args.batches.split(",")):
        cmd = [sys.executable, __file__, "--child", str(b), "--threads", str(args.threads),
               "--seconds", str(args.seconds), "--task", args.task, "--device", args.device]
        rates: dict[str, list[float]] = {m: [] for m in modes}
        compile_s: dict[str, list[float]] = {m: [] for m in modes}
        reset_ms: dict[str, list[float]] = {m: [] for m in modes}
        for _ in range(args.pairs):
            for mode in modes:
                env = {**os.environ, COMPILE_ENV: mode}
                out = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True, env=env)
                                 .stdout.strip().splitlines()[-1])
                if mode != "off" and not out["compiled"]:
                    raise SystemExit(f"env_throughput.py: the compiled simulator ({mode}) did not build here")
                rates[mode].append(out["env_steps_per_s"])
                compile_s[mode].append(out["compile_s"])
                reset_ms[mode].append(out["ms_per_reset"])
        med = {m: statistics.median(v) for m, v in rates.items()}
        for mode, value in med.items():
            print(f"env_throughput,B={b} compile={mode},env_steps_per_s,{value:.0f},1/s")
            # a partial reset (the envs that just ended), the part of a step the compiled reset speeds up
            print(f"env_throughput,B={b} compile={mode},ms_per_reset,{statistics.median(reset_ms[mode]):.3f},ms")
            if mode != "off":
                print(f"env_throughput,B={b} compile={mode},ratio_vs_eager,{value / med['off']:.2f},x")
                print(f"env_throughput,B={b} compile={mode},compile_s_per_process,"
                      f"{statistics.median(compile_s[mode]):.1f},s", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", default="1,8,64,512,4096")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch intra-op threads (2 helps large B only on otherwise idle cores)")
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--task", default="surcomb4")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--wrappers", action="store_true", help="also the framework wrappers (see above)")
    parser.add_argument("--compile", default="off",
                        help="the simulator's compile mode (off, ticks, step); several, e.g. off,step: each in "
                             "alternating child processes at each B, with ratios to off")
    parser.add_argument("--pairs", type=int, default=3, help="alternating rounds per B when --compile names several")
    parser.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--child-wrapper", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child is not None and args.child_wrapper is not None:
        print(json.dumps(measure_wrapper(args.child_wrapper, args.child, args.threads, args.seconds, args.task)))
        return
    if args.child is not None:
        print(json.dumps(measure(args.child, args.threads, args.seconds, args.task, args.device)))
        return
    from trama_cli.devices import resolve_device
    from trama_cli.errors import UserError

    try:
        args.device = resolve_device(args.device)  # a device this machine lacks: one line, before any child runs
    except UserError as err:
        print(f"Error: {err}", file=sys.stderr)
        sys.exit(2)
    print("benchmark,case,metric,value,unit")
    modes = [m.strip() for m in args.compile.split(",")]
    if len(modes) > 1:
        compare_modes(args, ["off", *[m for m in modes if m != "off"]])
        return
    os.environ[COMPILE_ENV] = modes[0]
    for b in (int(x) for x in args.batches.split(",")):
        cmd = [sys.executable, __file__, "--child", str(b), "--threads", str(args.threads),
               "--seconds", str(args.seconds), "--task", args.task, "--device", args.device]
        out = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.strip().splitlines()[-1])
        case = f"B={b}" + ("" if args.device == "cpu" else f"_{args.device}")
        print(f"env_throughput,{case},env_steps_per_s,{out['env_steps_per_s']:.0f},1/s")
        print(f"env_throughput,{case},ms_per_batched_step,{out['ms_per_batched_step']:.2f},ms")
        # CPU time of the process: on a shared machine this shows how much of the wall time was ours.
        print(f"env_throughput,{case},env_steps_per_cpu_s,{out['env_steps_per_cpu_s']:.0f},1/s")
        print(f"env_throughput,{case},peak_rss,{out['peak_rss_mib']:.0f},MiB", flush=True)
        print(f"env_throughput,{case},compiled,{out['compiled']:.0f},bool", flush=True)
    if not args.wrappers:
        return
    base = [sys.executable, __file__, "--threads", str(args.threads), "--seconds", str(args.seconds), "--task", args.task]
    for kind, batches in WRAPPER_BATCHES.items():
        for b in batches:
            native = child_json([*base, "--child", str(b), "--device", "cpu"])
            wrapped = child_json([*base, "--child", str(b), "--child-wrapper", kind])
            ratio = wrapped["env_steps_per_s"] / native["env_steps_per_s"]
            print(f"env_throughput,native B={b},env_steps_per_s,{native['env_steps_per_s']:.0f},1/s")
            print(f"env_throughput,{kind} B={b},env_steps_per_s,{wrapped['env_steps_per_s']:.0f},1/s")
            print(f"env_throughput,{kind} B={b},ratio_to_native,{ratio:.2f},x", flush=True)


if __name__ == "__main__":
    main()
