"""Training-core throughput. Prints CSV rows: benchmark,case,metric,value,unit.

Cases
- learner update (ms, median of --repeats after warm-up) for QMIX / QPLEX / VDN at batch 32 x T x 5 agents,
  protoss 5v5 shapes (obs 92, state 130, 11 actions), T = 100 and 200, with the learner's default GRU
  (the compiled kernel where it builds; the `gru_kernel` row says), plus QMIX on torch's GRU and the
  GRUCell-loop reference at T = 100;
- one GRU unroll, forward + backward, at [160 rows, 101 steps, 64]: compiled kernel vs torch's GRU;
- a QPLEX update on a batch filled like real ones (~61%): GRU unrolls skipping padding vs every slot;
- TRAMA vs QPLEX update (ms, mean of --trama-updates interleaved updates, VQ-VAE steps at their real rate;
  "unlabelled" = before the first clustering; pi_zeta's unroll and backward alone, the ratio's floor) and
  their ratio (target <= 1.3x), clustering at M = 5000
  (target <= 0.3 s) and classifier training per call (target <= 2 s), from benchmarks/trama_costs.py;
- replay buffer bytes for 5000 protoss 5v5 episodes at T = 200 (float16 and float32 obs/state);
- float16 storage error measured on real simulator observations/states and its effect on Q-values;
- every method's update as the loop makes it (`bench_methods`: the method's hooks around the learner update,
  memories filled from real surcomb4 episodes, past every warm-up), interleaved, its ratio to QPLEX's, beside
  the ratios of the TRAMA paper's training-time table (EMC, MASER, RODE vs TRAMA, 5M steps);
- whole training: env-steps/s of `--train-steps` env steps (default 50k) of surcomb4 per method (`--methods`,
  default every registered one; `--train-methods` narrows the training rows), default config, for each B of
  `--train-batch-envs` and simulator device of `--train-sim-devices`.

`--device cuda` runs the networks and the learner on the GPU (each timed update includes moving its batch
from host memory, as in training); the compiled-kernel and padding-skip rows are CPU-only and left out.
On a GPU machine:

    .venv/bin/python benchmarks/train_throughput.py --device cuda --train-methods qplex,trama \
        --train-sim-devices cpu,cuda --train-batch-envs 8,128

Run: .venv/bin/python benchmarks/train_throughput.py [--threads 2] [--train-steps 50000] [--train-methods qplex]
     [--skip-train] [--skip-trama] [--skip-methods] [--methods qplex,emc]
"""

from __future__ import annotations

import argparse
import resource
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import torch

from trama_cli.allocator import keep_freed_memory
from trama_cli.config import Config
from trama_cli.learn.buffer import ReplayBuffer
from trama_cli.learn.episodes import Episodes
from trama_cli.learn.learner import QLearner
from trama_cli.learn.methods import EnvSpec
from trama_cli.learn.registry import build_method
from trama_cli.nets.agent import Extra, RNNAgent, agent_input_dim, build_agent_inputs
from trama_cli.nets.gru_sequence import kernel_available
from trama_cli.threads import DEFAULT_TRAIN_THREADS

PROTOSS = EnvSpec(n_agents=5, n_actions=11, obs_dim=92, state_dim=130, episode_limit=200, unit_dim=8)


def row(case: str, metric: str, value: float, unit: str) -> None:
    print(f"train_throughput,{case},{metric},{value:.6g},{unit}", flush=True)


def synthetic_batch(b: int, t: int, spec: EnvSpec, seed: int = 0) -> Episodes:
    g = torch.Generator().manual_seed(seed)
    avail = torch.rand(b, t + 1, spec.n_agents, spec.n_actions, generator=g) > 0.3
    avail[..., 0] = True
    return Episodes(
        obs=torch.rand(b, t + 1, spec.n_agents, spec.obs_dim, generator=g),
        state=torch.rand(b, t + 1, spec.state_dim, generator=g),
        avail=avail,
        actions=torch.randint(0, spec.n_actions, (b, t, spec.n_agents), generator=g),
        reward=torch.rand(b, t, generator=g),
        terminated=torch.zeros(b, t, dtype=torch.bool),
        filled=torch.ones(b, t, dtype=torch.bool),
        lengths=torch.full((b,), t),
        task_ids=torch.zeros(b, dtype=torch.long),
    )


class GRUCellLoopAgent(RNNAgent):
    """Reference only: the same agent unrolled with a GRUCell loop over time (the straightforward way)."""

    def __init__(self, input_dim: int, n_actions: int, hidden_dim: int = 64) -> None:
        super().__init__(input_dim, n_actions, hidden_dim)
        self.cell = torch.nn.GRUCell(hidden_dim, hidden_dim)
        # Share the GRU's parameters, so both agents are the same function.
        self.cell.weight_ih, self.cell.weight_hh = self.rnn.weight_ih_l0, self.rnn.weight_hh_l0
        self.cell.bias_ih, self.cell.bias_hh = self.rnn.bias_ih_l0, self.rnn.bias_hh_l0

    def unroll(
        self,
        inputs: torch.Tensor,
        h0: torch.Tensor,
        kernel: str = "auto",
        extra: Extra = None,
        steps: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        # `kernel` and `steps` are ignored: this is the reference being compared against, every step computed.
        b, t, a, _ = inputs.shape
        x = torch.relu(self._fc1(inputs, extra))  # [B, T, A, H]
        h = h0.reshape(b * a, self.hidden_dim)
        outs = []
        for step in range(t):
            h = self.cell(x[:, step].reshape(b * a, -1), h)
            outs.append(h.view(b, a, self.hidden_dim))
        q = self.fc2(torch.stack(outs, dim=1))  # [B, T, A, n]
        return q, h.view(b, a, self.hidden_dim)


def make_learner(
    method: str, agent_cls: type[RNNAgent] = RNNAgent, gru_kernel: str = "auto", device: str = "cpu"
) -> QLearner:
    torch.manual_seed(0)
    cfg = Config(method=method)
    cfg = replace(cfg, learner=replace(cfg.learner, gru_kernel=gru_kernel))
    m = build_method(cfg, PROTOSS, torch.Generator().manual_seed(0))
    agent = agent_cls(agent_input_dim(PROTOSS.obs_dim, PROTOSS.n_actions, PROTOSS.n_agents), PROTOSS.n_actions)
    mixer = m.build_mixer()
    dev = torch.device(device)
    m.to(dev)
    return QLearner(agent.to(dev), mixer.to(dev), m, cfg.learner)


def sync(device: torch.device) -> None:
    """Wait for the GPU's queued work, so a timer sees it (a no-op on the CPU)."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def bench_updates(cases: dict[str, QLearner], t: int, repeats: int, device: str = "cpu") -> tuple[dict[str, float], float]:
    """(median ms per update per case, page faults per update over all cases); cases are interleaved so machine
    load affects them alike. The faults show what trama_cli/allocator.py saves: run once more with
    TRAMA_KEEP_FREED_MEMORY=0 to compare. The batch starts in host memory (the replay buffer's) and each
    update moves it to `device`, as in training."""
    dev = torch.device(device)
    batch = synthetic_batch(32, t, PROTOSS)
    for learner in cases.values():
        for _ in range(2):
            learner.update(batch.to(dev))
    times: dict[str, list[float]] = {name: [] for name in cases}
    faults0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(repeats):
        for name, learner in cases.items():
            sync(dev)
            t0 = time.perf_counter()
            learner.update(batch.to(dev))
            sync(dev)
            times[name].append(time.perf_counter() - t0)
    faults = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults0) / (repeats * len(cases))
    return {name: 1000 * statistics.median(v) for name, v in times.items()}, faults


def bench_gru(repeats: int, t: int = 101, n: int = 160, h: int = 64, device: str = "cpu") -> None:
    """One GRU unroll, forward + backward, at the learner's shapes (B*A = 160 rows, T+1 = 101 steps): the compiled
    kernel vs torch's GRU, interleaved (medians); on a GPU torch's (cuDNN) only."""
    from trama_cli.nets.gru_sequence import gru_unroll

    dev = torch.device(device)
    torch.manual_seed(0)
    rnn = torch.nn.GRU(h, h).to(dev)
    x = torch.randn(t, n, h, device=dev, requires_grad=True)
    h0 = torch.zeros(n, h, device=dev)
    kernels = ["aten", "cpp"] if kernel_available() and dev.type == "cpu" else ["aten"]
    times: dict[str, list[float]] = {k: [] for k in kernels}
    for i in range(repeats + 2):
        for k in kernels:
            sync(dev)
            t0 = time.perf_counter()
            out, _ = gru_unroll(rnn, x, h0, k)
            out.sum().backward()
            sync(dev)
            if i >= 2:
                times[k].append(time.perf_counter() - t0)
    suffix = "" if dev.type == "cpu" else f"_{dev.type}"
    for k, v in times.items():
        row(f"gru_unroll_fwd_bwd_n{n}_t{t}_h{h}_{k}{suffix}", "ms", 1000 * statistics.median(v), "ms")


def bench_padding(repeats: int, t: int = 100) -> None:
    """A QPLEX update on a batch filled like real ones (lengths 30-100, ~61% of slots real, longest first as
    sampled), three ways, interleaved, medians, one learner: `packed` (the default: fc1, the GRU and fc2 on the
    episodes' own slots, nets/agent.py), `grid_skip` (the whole padded grid through fc1 and fc2, the GRU skipping
    rows past their episode: the default before the packing) and `every_slot` (nothing skipped)."""

    batch = synthetic_batch(32, t, PROTOSS)
    g = torch.Generator().manual_seed(1)
    lengths = torch.sort(torch.randint(30, t + 1, (32,), generator=g), descending=True).values
    lengths[0] = t
    steps = torch.arange(t)
    batch.lengths, batch.filled = lengths, steps[None] < lengths[:, None]
    batch.terminated = steps[None] == (lengths - 1)[:, None]
    learner = make_learner("qplex")
    fill = float(batch.filled.float().mean())
    report_unroll_cases(f"update_qplex_b32_t{t}_fill{round(100 * fill)}", unroll_cases(learner.update, [batch], repeats))


def unroll_cases(update: Callable[[Episodes], object], batches: list[Episodes], repeats: int) -> dict[str, float]:
    """Median ms of `update` per batch under each way of unrolling the agent (`bench_padding`), interleaved
    batch by batch; the batches are cycled."""
    from trama_cli.nets.agent import RNNAgent

    packed = RNNAgent.unroll
    cases = {
        "packed": packed,
        "grid_skip": lambda self, x, h0, kernel="auto", extra=None, steps=None: self._unroll_grid(x, h0, kernel, extra, steps),
        "every_slot": lambda self, x, h0, kernel="auto", extra=None, steps=None: self._unroll_grid(x, h0, kernel, extra, None),
    }
    times: dict[str, list[float]] = {case: [] for case in cases}
    try:
        for i in range(repeats + 2):
            for case, unroll in cases.items():
                RNNAgent.unroll = unroll
                t0 = time.perf_counter()
                update(batches[i % len(batches)])
                if i >= 2:
                    times[case].append(time.perf_counter() - t0)
    finally:
        RNNAgent.unroll = packed
    return {case: 1000 * statistics.median(v) for case, v in times.items()}


def report_unroll_cases(case: str, ms: dict[str, float]) -> None:
    for name, value in ms.items():
        row(f"{case}_{name}", "ms_per_update", value, "ms")
    row(case, "speedup_packed_vs_grid_skip", ms["grid_skip"] / ms["packed"], "x")
    row(case, "speedup_packed_vs_every_slot", ms["every_slot"] / ms["packed"], "x")


def bench_padding_real(repeats: int) -> None:
    """`bench_padding` on real batches: QPLEX's update on batches of 32 sampled from 128 surcomb4 episodes
    (random actions, as early in training; later episodes vary more in length, so more is padding)."""
    from trama_cli.learn.build import build, default_env_factory
    from trama_cli.learn.experiment import resolve_new_config
    from trama_cli.learn.runner import run_episodes

    c = build(resolve_new_config("surcomb4", "qplex", 0, 1_000_000, 32, []), default_env_factory("sim", "cpu"))
    for _ in range(4):
        episodes, _ = run_episodes(c.env, c.agent, c.method, epsilon=1.0, test=False, generator=c.explore_gen)
        c.buffer.insert(episodes)
    batches = [c.buffer.sample(32, c.sample_gen) for _ in range(8)]
    fill = statistics.mean(float(b.filled.float().mean()) for b in batches)
    report_unroll_cases(f"update_qplex_surcomb4_b32_fill{round(100 * fill)}", unroll_cases(c.learner.update, batches, repeats))


def bench_buffer() -> None:
    for dtype in (torch.float16, torch.float32):
        buf = ReplayBuffer(5000, 200, 5, 92, 130, 11, obs_dtype=dtype)
        name = str(dtype).replace("torch.", "")
        row(f"buffer_5000x200_protoss5v5_{name}", "bytes", buf.nbytes(), "B")
        row(f"buffer_5000x200_protoss5v5_{name}", "gib", buf.nbytes() / 2**30, "GiB")


def bench_float16() -> None:
    """Round-trip error of float16 storage on real simulator data, and the Q-value change it causes."""
    from trama_cli.envs import make_env
    from trama_cli.learn.runner import run_episodes
    from trama_cli.methods.factorisation import VDN

    env = make_env("surcomb4", 32, 0)
    spec = EnvSpec.from_env_info(env.env_info)
    torch.manual_seed(0)
    agent = RNNAgent(agent_input_dim(spec.obs_dim, spec.n_actions, spec.n_agents), spec.n_actions)
    eps, _ = run_episodes(env, agent, VDN(Config(), spec, torch.Generator()), epsilon=1.0, test=False,
                          generator=torch.Generator().manual_seed(0))
    obs16 = eps.obs.half().float()
    state16 = eps.state.half().float()
    row("float16_storage", "obs_max_abs_error", float((obs16 - eps.obs).abs().max()), "abs")
    row("float16_storage", "state_max_abs_error", float((state16 - eps.state).abs().max()), "abs")
    last = torch.cat([torch.full_like(eps.actions[:, :1], -1), eps.actions], dim=1)
    h0 = torch.zeros(eps.batch_size, spec.n_agents, agent.hidden_dim)
    with torch.no_grad():
        q32, _ = agent.unroll(build_agent_inputs(eps.obs, last, spec.n_actions), h0)
        q16, _ = agent.unroll(build_agent_inputs(obs16, last, spec.n_actions), h0)
    mask = eps.filled
    diff = (q32[:, :-1] - q16[:, :-1]).abs()[mask]
    row("float16_storage", "q_max_abs_diff", float(diff.max()), "abs")
    row("float16_storage", "q_abs_mean", float(q32[:, :-1].abs()[mask].mean()), "abs")
    greedy_changed = (q32[:, :-1].argmax(-1) != q16[:, :-1].argmax(-1))[mask].float().mean()
    row("float16_storage", "greedy_action_changed_share", float(greedy_changed), "share")


# The TRAMA paper's training-time table (hours on one RTX 3090): SurComb3 and p5_vs_5 at 5M steps.
PAPER_TRAINING_HOURS_5M = {
    "surcomb3": {"emc": 21.6, "maser": 23.5, "rode": 20.6, "trama": 15.1},
    "p5_vs_5": {"emc": 23.2, "maser": 21.8, "rode": 15.0, "trama": 12.8},
}


def bench_methods(repeats: int, methods: list[str], device: str = "cpu", t_env: int = 2_000_000) -> dict[str, float]:
    """Every method's learner update as the loop makes it (learn/loop.py update_once: before_update, the update,
    a VQ-VAE step when due, after_update, targets when due) on batches of 32 sampled from a buffer of 128 real
    surcomb4 episodes (random actions, stored through the method's own hook, so its memories hold them), at a
    t_env past every warm-up, default config. Methods are interleaved update by update; rows: median ms and the
    ratio to QPLEX. Returns {method: ms}."""
    from trama_cli.learn.build import build, default_env_factory
    from trama_cli.learn.counters import Counters
    from trama_cli.learn.experiment import resolve_new_config
    from trama_cli.learn.loop import after_store, update_once
    from trama_cli.learn.runner import run_episodes

    factory = default_env_factory("sim", "cpu")
    built, counters = {}, {}
    for m in methods:
        cfg = replace(resolve_new_config("surcomb4", m, 0, 10 * t_env, 32, []), device=device)  # the task's defaults
        c = build(cfg, factory)
        counters[m] = Counters(t_env=t_env)
        for _ in range(4):
            episodes, _ = run_episodes(c.env, c.agent, c.method, epsilon=1.0, test=False, generator=c.explore_gen)
            counters[m].episode += episodes.batch_size
            after_store(c, counters[m], c.buffer.insert(episodes), t_env, counters[m].episode)
        built[m] = c
    dev = torch.device(device)
    times: dict[str, list[float]] = {m: [] for m in methods}
    for i in range(repeats + 2):
        for m, c in built.items():
            batch = c.buffer.sample(32, c.sample_gen).to(c.device)
            counters[m].episode += 1
            sync(dev)
            t0 = time.perf_counter()
            update_once(c, counters[m], batch, t_env, counters[m].episode)
            sync(dev)
            if i >= 2:
                times[m].append(time.perf_counter() - t0)
    on = "" if dev.type == "cpu" else f"_{dev.type}"
    ms = {m: 1000 * statistics.median(v) for m, v in times.items()}
    for m, value in ms.items():
        row(f"update_{m}_surcomb4_b32_loop{on}", "ms_per_update", value, "ms")
        if "qplex" in ms and m != "qplex":
            row(f"update_{m}_surcomb4_b32_loop{on}", "ratio_vs_qplex", value / ms["qplex"], "x")
    for task, hours in PAPER_TRAINING_HOURS_5M.items():
        for m in ("emc", "maser", "rode"):
            row(f"paper_training_time_{task}_5M", f"ratio_{m}_vs_trama", hours[m] / hours["trama"], "x")
    return ms


def bench_training(
    steps: int, gru_kernel: str = "auto", method: str = "qplex", *, device: str = "cpu", sim_device: str = "cpu",
    batch_envs: int = 8,
) -> None:
    from trama_cli.learn.build import default_env_factory
    from trama_cli.learn.loop import train
    from trama_cli.runs import RunFolder

    cfg = Config(task="surcomb4", method=method, seed=0, t_max=steps, batch_envs=batch_envs, device=device)
    cfg = replace(cfg, explore=replace(cfg.explore, epsilon_anneal_steps=50_000),
                  learner=replace(cfg.learner, gru_kernel=gru_kernel), env=replace(cfg.env, sim_device=sim_device))
    with tempfile.TemporaryDirectory() as tmp:
        run = RunFolder.create(Path(tmp) / "run", cfg)
        t0 = time.perf_counter()
        counters = train(cfg, run, default_env_factory("sim", sim_device))
        elapsed = time.perf_counter() - t0
    case = f"surcomb4_{method}_{steps}steps_B{cfg.batch_envs}" + ("" if gru_kernel == "auto" else f"_gru_{gru_kernel}")
    if device != "cpu" or sim_device != "cpu":
        case += f"_nets_{device}_sim_{sim_device}"
    row(case, "env_steps_per_s", counters.t_env / elapsed, "steps/s")
    row(case, "wall_s", elapsed, "s")
    row(case, "episodes", counters.episode, "episodes")


def bench_trama(updates: int, device: str = "cpu") -> None:
    """TRAMA vs QPLEX update time (target <= 1.3x; paper ~1.2x) and the paper's Table "Computational costs of
    TRAMA modules" rows (clustering at M = 5000 <= 0.3 s, classifier training per call <= 2 s), from
    benchmarks/trama_costs.py."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import trama_costs

    on = "" if device == "cpu" else f"_{torch.device(device).type}"
    for t in (100, 200):
        costs = trama_costs.update_costs(T=t, updates=updates, device=device)
        for case in ("qplex", "trama", "trama_unlabelled", "predictor"):
            row(f"update_{case}_b32_t{t}_a5_interleaved{on}", "ms_per_update", costs[case], "ms")
        # The floor of the TRAMA ratio: pi_zeta's BPTT alone, against the QPLEX update it is added to.
        row(f"predictor_alone_b32_t{t}_a5", "ratio_vs_qplex", costs["ratio_predictor_vs_qplex"], "x")
        row(f"update_trama_b32_t{t}_a5", "ratio_vs_qplex", costs["ratio_trama_vs_qplex"], "x")
        row(f"update_trama_unlabelled_b32_t{t}_a5", "ratio_vs_qplex", costs["ratio_unlabelled_vs_qplex"], "x")
    row("update_trama", "target_max_ratio", 1.3, "x")
    for case, seconds in trama_costs.clustering_costs(repeats=5).items():
        row(f"trama_clustering_M5000_{case}", "seconds_median", seconds, "s")
    row("trama_clustering_M5000", "target_max", 0.3, "s")
    seconds, loss = trama_costs.classifier_cost(repeats=2)  # f_psi trains on the host (numpy), any device
    row("trama_classifier_M5000_minibatch32", "seconds_median", seconds, "s")
    row("trama_classifier_M5000_minibatch32", "final_loss", loss, "nats")
    row("trama_classifier_M5000", "target_max", 2.0, "s")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=DEFAULT_TRAIN_THREADS,
                        help="torch threads (default: trama train's; the README's update rows pass 2)")
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--train-steps", type=int, default=50_000)
    parser.add_argument("--skip-train", action="store_true")
    parser.add_argument("--train-gru-kernel", default="auto", choices=["auto", "cpp", "aten"],
                        help="learner.gru_kernel of the whole-training case (aten: torch's GRU, for comparison)")
    parser.add_argument("--skip-trama", action="store_true", help="skip the TRAMA update / clustering / classifier rows")
    parser.add_argument("--skip-methods", action="store_true", help="skip the every-method vs QPLEX update rows")
    parser.add_argument("--methods", default="all",
                        help="comma-separated methods of the per-update and whole-training rows (all: every registered one)")
    parser.add_argument("--train-methods", default=None,
                        help="comma-separated methods of the whole-training case (default: --methods)")
    parser.add_argument("--trama-updates", type=int, default=20, help="updates timed per TRAMA-ratio case (a multiple of 10: one VQ-VAE step per 10)")
    parser.add_argument("--device", default="cpu", help="device of the networks and the learner: cpu, cuda or cuda:N")
    parser.add_argument("--train-batch-envs", default="8", help="comma-separated B of the whole-training cases, e.g. 8,128")
    parser.add_argument("--train-sim-devices", default="cpu", help="comma-separated simulator devices of the whole-training cases, e.g. cpu,cuda")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    from trama_cli.devices import device_info, resolve_device

    device = resolve_device(args.device)
    sim_devices = [resolve_device(d.strip(), "--train-sim-devices") for d in args.train_sim_devices.split(",")]
    batch_envs = [int(b) for b in args.train_batch_envs.split(",")]
    # As the `trama` command does (trama_cli/allocator.py): updates reuse freed memory. 1 = applied.
    applied = keep_freed_memory()
    print("benchmark,case,metric,value,unit")
    info = device_info(device)
    print(f"# device {info['device']}: {info['device_name']}", flush=True)
    row("allocator", "keep_freed_memory", float(applied), "bool")
    on_cpu = torch.device(device).type == "cpu"

    # 1: the learner's GRU unrolls use the compiled kernel (learner.gru_kernel=auto found it), 0: torch's GRU.
    row("gru_kernel", "compiled", float(kernel_available() and on_cpu), "bool")
    suffix = "" if on_cpu else f"_{torch.device(device).type}"
    for t in (100, 200):
        cases = {m: make_learner(m, device=device) for m in ("qmix", "qplex", "vdn")}
        if t == 100:
            if on_cpu:
                cases["qmix_torch_gru"] = make_learner("qmix", gru_kernel="aten")  # learner.gru_kernel=aten
            cases["qmix_grucell_loop_reference"] = make_learner("qmix", GRUCellLoopAgent, device=device)
        times, faults = bench_updates(cases, t, args.repeats, device)
        for name, ms in times.items():
            row(f"update_{name}_b32_t{t}_a5{suffix}", "ms_per_update", ms, "ms")
        row(f"update_all_cases_b32_t{t}_a5{suffix}", "page_faults_per_update", faults, "faults")
        row(f"update_qplex_vs_qmix_b32_t{t}_a5{suffix}", "ratio", times["qplex"] / times["qmix"], "x")
        if t == 100:
            # The target as a ratio: 60 ms where the GRUCell loop takes about 95 ms on its machine.
            ratio = times["qmix"] / times["qmix_grucell_loop_reference"]
            row("update_qmix_vs_grucell_loop_b32_t100_a5", "ratio", ratio, "x")
            row("update_qmix_vs_grucell_loop_b32_t100_a5", "target_ratio_60_over_95", 60 / 95, "x")
    bench_gru(args.repeats, device=device)
    if on_cpu:  # the padding skip is the compiled CPU kernel's
        bench_padding(args.repeats)
        bench_padding_real(args.repeats)
    if not args.skip_trama:
        bench_trama(args.trama_updates, device)
    from trama_cli.methods import method_names

    methods = list(method_names()) if args.methods == "all" else [m.strip() for m in args.methods.split(",") if m.strip()]
    if not args.skip_methods:
        bench_methods(args.repeats, methods, device)
    bench_buffer()
    bench_float16()
    if not args.skip_train:
        train_methods = methods if args.train_methods is None else [m.strip() for m in args.train_methods.split(",") if m.strip()]
        for method in train_methods:
            for sim_device in sim_devices:
                for b in batch_envs:
                    bench_training(args.train_steps, args.train_gru_kernel, method, device=device,
                                   sim_device=sim_device, batch_envs=b)


if __name__ == "__main__":
    from trama_cli.errors import UserError

    try:
        main(sys.argv[1:])
    except UserError as err:  # e.g. --device cuda without CUDA: one line, exit 2
        print(f"Error: {err}", file=sys.stderr)
        sys.exit(2)
