"""Costs of TRAMA's own modules per call, as the paper's Table "Computational costs of TRAMA modules".

Targets (issue 4, §7): clustering at M = 5000 <= 0.3 s; classifier training per call <= 2 s; a TRAMA learner
update <= 1.3x a QPLEX update (paper: about 1.2x).
Paper (RTX 3090/4090 machines): clustering 0.13-0.3 s, classifier training 2-15 s.

    .venv/bin/python benchmarks/trama_costs.py [--threads 1] [--repeats 5] [--full-batch] [--updates 20]
        [--classifier-m 5000] [--no-autograd]

prints CSV rows `benchmark,case,metric,value,unit`. Embeddings are a synthetic 4-task mixture in d = 4
(the cost of K-means and of f_psi depends on M, d and n_cl, not on where the embeddings came from).
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch
import torch.nn.functional as F

from trama_cli.allocator import keep_freed_memory
from trama_cli.nets.trajectory_class import ClassPredictor, predictor_loss
from trama_cli.nets.vqvae import StateVQVAE
from trama_cli.trama.classifier import ClassifierTrainer
from trama_cli.trama.clustering import TrajectoryClusterer
from trama_cli.trama.config import TramaConfig
from trama_cli.trama.coverage import batch_coverage_weights

HEADER = "benchmark,case,metric,value,unit"


def synthetic_embeddings(m: int, n_tasks: int = 4, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """[M, 4] sum-like embeddings (scale ~ tens, as sums over ~60 steps of codebook vectors) and task ids [M]."""
    g = torch.Generator().manual_seed(seed)
    centers = torch.randn(n_tasks, 4, generator=g) * 20
    ids = torch.randint(n_tasks, (m,), generator=g)
    return centers[ids] + 8 * torch.randn(m, 4, generator=g), ids


def median_seconds(fn: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def clustering_costs(m: int = 5000, repeats: int = 5) -> dict[str, float]:
    """Seconds per clustering call: first (k-means++, 10 restarts), carry-over (1 run), adaptive (3 n_cl)."""
    cfg = TramaConfig()
    x, ids = synthetic_embeddings(m)

    def first() -> None:
        TrajectoryClusterer(4, seed=0, silhouette_sample_size=cfg.silhouette_sample_size).fit(x, ids)

    warm = TrajectoryClusterer(4, seed=0, silhouette_sample_size=cfg.silhouette_sample_size)
    warm.fit(x, ids)
    adaptive = TrajectoryClusterer(
        4, seed=0, adaptive=True, silhouette_sample_size=cfg.silhouette_sample_size
    )
    adaptive.fit(x, ids)
    return {
        "first_kmeanspp_n_init10": median_seconds(first, repeats),
        "carry_over_n_init1": median_seconds(lambda: warm.fit(x, ids), repeats),
        "adaptive_3_candidates": median_seconds(lambda: adaptive.fit(x, ids), repeats),
    }


class AutogradClassifierTrainer(ClassifierTrainer):
    """f_psi trained through autograd, F.cross_entropy and torch.optim.Adam: the speed reference for the
    numpy loop, with the same initial weights, generators and minibatches."""

    def _train(
        self, x: torch.Tensor, y: torch.Tensor, epochs: int, batch: int, gen: torch.Generator
    ) -> float:
        assert self.model is not None and self.optimizer is not None
        M, last = x.shape[0], 0.0
        for _ in range(epochs):
            order = torch.randperm(M, generator=gen) if batch < M else torch.arange(M)
            total = 0.0
            for start in range(0, M, batch):
                idx = order[start : start + batch]
                loss = F.cross_entropy(self.model(x[idx]), y[idx])
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                self.optimizer.step()
                total += loss.item() * idx.numel()
            last = total / M
        return last


def classifier_cost(
    m: int = 5000, repeats: int = 3, *, full_batch: bool = False, autograd: bool = False
) -> tuple[float, float]:
    """(seconds per f_psi training call, final loss) on M clustered embeddings with the config's schedule
    (the released code's floor(M/32) epochs of minibatch 32; the paper gives none) or 300 full-batch epochs;
    `autograd`: through the autograd reference instead of the numpy loop."""
    cfg = TramaConfig()
    x, ids = synthetic_embeddings(m)
    labels = TrajectoryClusterer(4, seed=0).fit(x).labels
    epochs, batch = (300, None) if full_batch else (cfg.classifier_epochs, cfg.classifier_batch_size)
    torch.optim.Adam([torch.nn.Parameter(torch.zeros(1))])  # a process's first Adam imports torch._dynamo
    trainer_cls = AutogradClassifierTrainer if autograd else ClassifierTrainer
    trainer = trainer_cls(4, lr=cfg.classifier_lr, epochs=epochs, batch_size=batch, seed=0)
    losses: list[float] = []
    seconds = median_seconds(lambda: losses.append(trainer.fit(x, labels, 4)), repeats)
    return seconds, losses[0]


def vqvae_update_cost(batch: int = 32, T: int = 71, state_dim: int = 130, repeats: int = 10) -> float:
    """Seconds per VQ-VAE step on one learner batch [32, T, 130] (loss with J(t,k), backward, Adam)."""
    torch.manual_seed(0)
    model = StateVQVAE(state_dim)
    opt = torch.optim.Adam(model.parameters(), lr=5e-4)
    states, mask = torch.randn(batch, T, state_dim), torch.ones(batch, T, dtype=torch.bool)
    labels = torch.randint(4, (batch,))

    def step() -> None:
        w = batch_coverage_weights(labels, T, n_codes=256, n_cl=4)
        losses, _ = model.loss(states, mask, w)
        opt.zero_grad()
        losses.total.backward()
        opt.step()

    step()
    return median_seconds(step, repeats)


def predictor_update_cost(batch: int = 32, T: int = 71, n_agents: int = 5, input_dim: int = 108) -> float:
    """Seconds for pi_zeta's unroll + cross-entropy + backward on one learner batch [32, T, 5, 108]
    (what TRAMA adds to a QPLEX update besides the wider Q-network input)."""
    torch.manual_seed(0)
    net = ClassPredictor(input_dim, 4)
    x, labels = torch.randn(batch, T, n_agents, input_dim), torch.randint(4, (batch,))
    mask = torch.ones(batch, T, dtype=torch.bool)

    def step() -> None:
        net.zero_grad()
        predictor_loss(net(x)[0], labels, mask).backward()

    step()
    return median_seconds(step, 10)


class _NoBuffer:
    """Stands in for the replay buffer in after_update (the benchmark has no buffer to write codes to)."""

    def set_field(self, *args: object) -> None:
        return None


def sync(device: torch.device) -> None:
    """Wait for the GPU's queued work, so a timer sees it (a no-op on the CPU)."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def update_costs(T: int = 100, updates: int = 20, batch: int = 32, device: str = "cpu") -> dict[str, float]:
    """ms per learner update, QPLEX vs TRAMA (QPLEX mixer) at batch 32 x T x 5 agents, protoss 5v5 shapes.

    A TRAMA update is everything the loop runs per update: before_update (fresh codes, f_psi labels), the
    learner step (with f_g inputs and 0.1 x pi_zeta's CE) and after_update (VQ-VAE step every 10 episodes,
    i.e. every 10th update). Means over `updates` consecutive updates (a multiple of 10, so VQ-VAE steps are
    counted at their real rate), QPLEX and TRAMA interleaved so load changes hit both alike. "unlabelled" =
    before the first clustering (no labels: pi_zeta's CE, and its unroll, are skipped); "predictor" = pi_zeta's
    forward, CE and backward alone on the same batch. On `device` the batch starts in host memory and each
    timed update includes its move to the device, as in training."""
    from trama_cli.config import Config
    from trama_cli.learn.episodes import Episodes
    from trama_cli.learn.learner import QLearner
    from trama_cli.learn.loop import vqvae_step_due
    from trama_cli.learn.methods import EnvSpec
    from trama_cli.methods.factorisation import QPLEX
    from trama_cli.methods.trama import CLASS_FIELD, LABEL_FIELD, TramaMethod
    from trama_cli.nets.agent import RNNAgent, agent_input_dim
    from trama_cli.task_defaults import resolve

    spec = EnvSpec(n_agents=5, n_actions=11, obs_dim=92, state_dim=130, episode_limit=200, unit_dim=8)
    dev = torch.device(device)
    g = torch.Generator().manual_seed(0)
    avail = torch.rand(batch, T + 1, 5, 11, generator=g) > 0.3
    avail[..., 0] = True
    data = Episodes(
        obs=torch.rand(batch, T + 1, 5, 92, generator=g), state=torch.rand(batch, T + 1, 130, generator=g),
        avail=avail, actions=torch.randint(0, 11, (batch, T, 5), generator=g), reward=torch.rand(batch, T, generator=g),
        terminated=torch.zeros(batch, T, dtype=torch.bool), filled=torch.ones(batch, T, dtype=torch.bool),
        lengths=torch.full((batch,), T), task_ids=torch.zeros(batch, dtype=torch.long),
    )
    classes = torch.randint(0, 4, (batch, T + 1, 5), generator=g)

    def make(method: str) -> tuple[object, QLearner]:
        torch.manual_seed(0)
        cfg = resolve(Config(task="surcomb4", method=method))  # surcomb4's n_cl
        m = TramaMethod(cfg, spec, torch.Generator().manual_seed(0)) if method == "trama" else QPLEX(cfg, spec, g)
        agent = RNNAgent(agent_input_dim(92, 11, 5, m.extra_dim), 11)
        mixer = m.build_mixer()
        m.to(dev)
        return m, QLearner(agent.to(dev), mixer.to(dev), m, cfg.learner)

    qplex, q_learner = make("qplex")
    trama, t_learner = make("trama")
    # pi_zeta alone (its unroll, CE, backward) on the same batch: what a TRAMA update adds at the least,
    # since its BPTT is a second GRU of the agent's size; 1 + predictor/qplex is the ratio's floor.
    from trama_cli.nets.agent import build_agent_inputs

    last = torch.cat([torch.full_like(data.actions[:, :1], -1), data.actions], dim=1)
    base = build_agent_inputs(data.obs, last, 11)[:, :-1].to(dev)
    predictor = ClassPredictor(base.shape[-1], 4).to(dev)

    def predictor_step(labels: torch.Tensor, filled: torch.Tensor) -> None:
        predictor.zero_grad(set_to_none=True)
        (0.1 * predictor_loss(predictor(base)[0], labels, filled)).backward()

    times: dict[str, list[float]] = {"qplex": [], "trama": [], "trama_unlabelled": [], "predictor": []}
    last_vq_step = {"trama": 0, "trama_unlabelled": 0}
    for i in range(-2, updates):  # two warm-up rounds
        for case in times:
            labelled = case in ("trama", "predictor")
            labels = torch.randint(0, 4, (batch,), generator=g) if labelled else torch.full((batch,), -1)
            data.fields = {CLASS_FIELD: classes, LABEL_FIELD: labels}
            episode = 10 + i
            sync(dev)
            t0 = time.perf_counter()
            on = data.to(dev)
            if case == "qplex":
                q_learner.update(on)
            elif case == "predictor":
                predictor_step(on.fields[LABEL_FIELD], on.filled)
            else:
                trama.before_update(on, 0, episode)
                t_learner.update(on)
                if vqvae_step_due(trama.tc, episodes_since_step=episode - last_vq_step[case], t_env=0):  # the loop's rule
                    trama.vqvae_step(on)
                    last_vq_step[case] = episode
                trama.after_update(on, 0, episode, _NoBuffer())
            sync(dev)
            if i >= 0:
                times[case].append(time.perf_counter() - t0)
    out = {case: 1000 * statistics.fmean(v) for case, v in times.items()}
    out["ratio_trama_vs_qplex"] = out["trama"] / out["qplex"]
    out["ratio_unlabelled_vs_qplex"] = out["trama_unlabelled"] / out["qplex"]
    out["ratio_predictor_vs_qplex"] = out["predictor"] / out["qplex"]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument(
        "--full-batch", action="store_true", help="also time f_psi trained with 300 full-batch epochs"
    )
    parser.add_argument("--classifier-m", type=int, default=5000, help="embeddings f_psi trains on")
    parser.add_argument(
        "--no-autograd", action="store_true", help="skip f_psi's autograd reference (the slow side)"
    )
    parser.add_argument("--updates", type=int, default=20, help="updates timed per case of the update-time ratio (a multiple of 10)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    # As the `trama` command does (trama_cli/allocator.py): updates reuse freed memory. 1 = applied.
    applied = keep_freed_memory()
    print(HEADER)
    print(f"trama_costs,allocator,keep_freed_memory,{float(applied)},bool")
    for case, s in clustering_costs(repeats=args.repeats).items():
        print(f"trama_costs,clustering_M5000_{case},seconds_median,{s:.4f},s")
    print("trama_costs,clustering_M5000,target_max,0.3,s")
    m = args.classifier_m
    for schedule, full_batch in (("minibatch32", False), ("fullbatch300", True)):
        if full_batch and not args.full_batch:
            continue
        for path, autograd in (("numpy", False), ("autograd", True)):
            if autograd and args.no_autograd:
                continue
            repeats = 1 if autograd else max(1, args.repeats // 2)
            seconds, loss = classifier_cost(m, repeats, full_batch=full_batch, autograd=autograd)
            print(f"trama_costs,classifier_M{m}_{schedule}_{path},seconds_median,{seconds:.4f},s")
            print(f"trama_costs,classifier_M{m}_{schedule}_{path},final_loss,{loss:.6f},nats")
    print(f"trama_costs,classifier_M{m},target_max,2.0,s")
    print(f"trama_costs,vqvae_update_B32_T71_S130,seconds_median,{vqvae_update_cost():.4f},s")
    print(f"trama_costs,predictor_update_B32_T71_A5_F108,seconds_median,{predictor_update_cost():.4f},s")
    costs = update_costs(T=100, updates=args.updates)
    for case in ("qplex", "trama", "trama_unlabelled", "predictor"):
        print(f"trama_costs,update_{case}_B32_T100_A5,ms_mean,{costs[case]:.2f},ms")
    print(f"trama_costs,predictor_alone_B32_T100_A5,ratio_vs_qplex,{costs['ratio_predictor_vs_qplex']:.3f},x")
    print(f"trama_costs,update_trama_B32_T100_A5,ratio_vs_qplex,{costs['ratio_trama_vs_qplex']:.3f},x")
    print(f"trama_costs,update_trama_unlabelled_B32_T100_A5,ratio_vs_qplex,{costs['ratio_unlabelled_vs_qplex']:.3f},x")
    print("trama_costs,update_trama,target_max_ratio,1.3,x")


if __name__ == "__main__":
    main()
