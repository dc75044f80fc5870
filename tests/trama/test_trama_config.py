"""TramaConfig: paper defaults, validation with one clear message, ablations, per-task n_cl, schedules."""

from __future__ import annotations

import dataclasses

import pytest

from trama_cli.errors import UserError
from trama_cli.learn.loop import clustering_due, vqvae_step_due
from trama_cli.trama.config import ABLATIONS, TramaConfig, trama_field_names


def test_defaults_are_the_papers() -> None:
    cfg = TramaConfig()
    # Paper: n_c 256, d 4, lambda_vq 0.25, lambda_commit 0.125, lambda_cvr 0.125, n_freq^vq 10, n_psi 500,
    # Eq. 6 sum embedding, J(t,k), f_g trained, k-means++ with 10 restarts then centroid initialisation.
    assert (cfg.n_codes, cfg.latent_dim, cfg.vq_coef, cfg.commit_coef, cfg.coverage_coef) == (
        256,
        4,
        0.25,
        0.125,
        0.125,
    )
    assert (cfg.vqvae_update_interval_episodes, cfg.cluster_interval_episodes, cfg.kmeans_n_init_first) == (
        10,
        500,
        10,
    )
    assert (cfg.embedding, cfg.coverage_index, cfg.class_repr, cfg.class_repr_frozen) == (
        "sum",
        "jtk",
        "mlp",
        False,
    )
    assert cfg.centroid_carry_over and cfg.mixer == "qplex" and cfg.vqvae_every_update_until_t_env is None
    # Where the paper is silent, the released code's values (spec §4.5, §4.7): at least 3 distinct labels,
    # f_psi trained floor(M/32) passes of minibatches of 32.
    assert (cfg.cluster_min_distinct, cfg.classifier_epochs, cfg.classifier_batch_size) == (3, None, 32)
    assert cfg.codebook_vq_grad == "paper" and cfg.cluster_interval_t_env is None
    assert cfg.ablation_names() == ()


def test_every_field_has_a_docstring() -> None:
    import inspect

    source = inspect.getsource(TramaConfig)
    for name in trama_field_names():
        after = source.split(f"    {name}:", 1)[1]
        assert after.split("\n", 2)[1].strip().startswith('"""'), name


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"embedding": "avg"}, "trama.embedding must be one of sum, mean"),
        ({"mixer": "vdn"}, "trama.mixer must be one of qplex, qmix"),
        ({"n_cl": 1}, "trama.n_cl must be >= 2"),
        ({"n_cl_min": 5, "n_cl_max": 3}, "n_cl_min"),
        ({"cluster_min_samples": 6000}, "cluster_min_samples"),
        ({"n_cl": 4, "cluster_min_samples": 4}, r"cluster_min_samples \(4\) must be greater than n_cl \(4\)"),
        ({"classifier_epochs": 0}, "classifier_epochs"),
        ({"cluster_min_distinct": 0}, "cluster_min_distinct must be >= 1 or null"),
        ({"cluster_interval_t_env": 0}, "cluster_interval_t_env must be >= 1 or null"),
        ({"codebook_vq_grad": "mean"}, "trama.codebook_vq_grad must be one of paper, code"),
    ],
)
def test_bad_values_raise_one_clear_user_error(changes: dict, message: str) -> None:
    with pytest.raises(UserError, match=message):
        TramaConfig(**changes)


def test_a_task_default_n_cl_is_checked_against_cluster_min_samples_when_it_is_filled_in() -> None:
    from dataclasses import replace

    cfg = TramaConfig(cluster_min_samples=4)  # n_cl null: the task's value comes later (task_defaults)
    assert cfg.n_cl is None
    assert replace(cfg, n_cl=3).n_cl == 3
    with pytest.raises(UserError, match="must be greater than n_cl"):
        replace(cfg, n_cl=4)


def test_ablations_combine_and_name_themselves() -> None:
    cfg = TramaConfig().with_ablations(["no-init", "one-hot"])
    assert not cfg.centroid_carry_over and cfg.class_repr == "one_hot" and cfg.coverage_index == "jtk"
    assert cfg.ablation_names() == ("no-init", "one-hot")
    every = TramaConfig().with_ablations(list(ABLATIONS))
    assert every.ablation_names() == ("no-init", "jt", "one-hot", "constant-class")
    with pytest.raises(UserError, match="unknown ablation 'one_hot'; valid: no-init, jt, one-hot, constant-class"):
        TramaConfig().with_ablations(["one_hot"])


def test_per_task_n_cl_from_the_paper_table() -> None:
    from trama_cli.config import Config
    from trama_cli.task_defaults import resolve
    from trama_cli.tasks import TASKS

    expected = {
        "surcomb3": 4,
        "resurcomb3": 6,
        "surcomb4": 4,
        "resurcomb4": 8,
        "p5_vs_5": 8,
        "MMM2": 3,
        "6h_vs_8z": 4,
    }
    assert {t: resolve(Config(task=t)).trama.n_cl for t in expected} == expected
    assert resolve(Config(task="surcomb3", trama=TramaConfig(n_cl=5))).trama.n_cl == 5
    with pytest.raises(UserError, match="--n-cl"):
        resolve(Config(task="nosuchtask"))
    assert {t.n_cl for t in TASKS.values()} <= {3, 4, 6, 8}


def test_vqvae_schedule_paper_and_code_option() -> None:
    paper = TramaConfig()
    assert not vqvae_step_due(paper, episodes_since_step=9, t_env=100)
    assert vqvae_step_due(paper, episodes_since_step=10, t_env=10**6)
    code = dataclasses.replace(paper, vqvae_every_update_until_t_env=50_000)
    assert vqvae_step_due(code, episodes_since_step=0, t_env=50_000)
    assert not vqvae_step_due(code, episodes_since_step=3, t_env=50_001)


def test_clustering_schedule() -> None:
    cfg = TramaConfig()
    kw = {"episodes_since_clustering": 0, "t_env_since_clustering": 10**6, "t_env": 100_000, "n_sequences": 1000,
          "ever_clustered": False}
    assert clustering_due(cfg, **kw)  # first time: as soon as allowed
    assert not clustering_due(cfg, **(kw | {"t_env": 99_999}))
    assert not clustering_due(cfg, **(kw | {"n_sequences": 999}))
    assert not clustering_due(cfg, **(kw | {"ever_clustered": True, "episodes_since_clustering": 499}))
    assert clustering_due(cfg, **(kw | {"ever_clustered": True, "episodes_since_clustering": 500}))
    # released code: also every 50k env steps, whichever interval comes first
    code = dataclasses.replace(cfg, cluster_interval_t_env=50_000)
    later = kw | {"ever_clustered": True, "episodes_since_clustering": 10}
    assert not clustering_due(code, **(later | {"t_env_since_clustering": 49_999}))
    assert clustering_due(code, **(later | {"t_env_since_clustering": 50_000}))
    assert not clustering_due(cfg, **(later | {"t_env_since_clustering": 50_000}))  # paper: n_psi only


def test_adaptive_start_must_lie_in_bounds() -> None:
    with pytest.raises(UserError, match=r"\[n_cl_min, n_cl_max\] = \[2, 6\]"):
        TramaConfig(adaptive_n_cl=True, n_cl=8, n_cl_max=6)
    assert TramaConfig(n_cl=8, n_cl_max=6).n_cl == 8  # bounds only matter when adaptive


def test_config_round_trips_through_a_plain_dict() -> None:
    cfg = TramaConfig(n_cl=6, embedding="mean", classifier_batch_size=32).with_ablations(["jt"])
    assert TramaConfig(**dataclasses.asdict(cfg)) == cfg


def test_cli_options_set_fields_and_label() -> None:
    from trama_cli.trama.config import TramaConfig, run_label, with_cli_options

    base = TramaConfig()
    assert run_label(base) == "trama"
    cfg = with_cli_options(base, mixer="qmix", n_cl="6", ablation="jt,no-init")
    assert (cfg.mixer, cfg.n_cl, cfg.adaptive_n_cl) == ("qmix", 6, False)
    assert not cfg.centroid_carry_over and cfg.coverage_index == "jt" and cfg.class_repr == "mlp"
    assert run_label(cfg) == "trama-qmix+no-init+jt"  # ABLATIONS order, whatever order was typed
    auto = with_cli_options(base, n_cl="auto", ablation="one-hot")
    assert auto.n_cl is None and auto.adaptive_n_cl and auto.class_repr == "one_hot"
    assert run_label(auto) == "trama+one-hot"
    assert with_cli_options(base) == base


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"mixer": "vdn"}, "--mixer must be one of qplex, qmix"),
        ({"n_cl": "1"}, "--n-cl must be an integer >= 2 or 'auto'"),
        ({"n_cl": "four"}, "--n-cl must be an integer >= 2 or 'auto'"),
        ({"ablation": "no-init,bogus"}, "unknown ablation 'bogus'"),
        ({"ablation": ","}, "unknown ablation"),
    ],
)
def test_cli_options_reject_bad_values(kwargs, message) -> None:
    from trama_cli.errors import UserError
    from trama_cli.trama.config import TramaConfig, with_cli_options

    with pytest.raises(UserError, match=message):
        with_cli_options(TramaConfig(), **kwargs)
