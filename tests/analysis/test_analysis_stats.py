import numpy as np
import pytest
from scipy import stats as sps

from trama_cli.analysis import stats


def test_mean_std_matches_hand_values_and_drops_nan():
    m, s = stats.mean_std(np.array([1.0, 2.0, 3.0, 6.0, np.nan]))
    assert m == pytest.approx(3.0)
    assert s == pytest.approx(np.sqrt((4 + 1 + 0 + 9) / 4))  # ddof=0


def test_sem_uses_sample_std():
    assert stats.sem(np.array([1.0, 2.0, 3.0, 6.0])) == pytest.approx(np.sqrt(14 / 3) / 2)
    assert stats.sem(np.array([5.0])) == 0.0


def test_iqm_is_mean_of_middle_half():
    # 8 values: drop the 2 lowest and 2 highest -> mean(3, 4, 5, 6)
    assert stats.iqm(np.array([[8, 1], [7, 2], [6, 3], [5, 4]])) == pytest.approx(4.5)
    # An outlier moves the mean but not the IQM.
    assert stats.iqm(np.array([1, 2, 3, 4, 5, 6, 7, 1000.0])) == pytest.approx(4.5)


def test_stratified_draws_resample_within_each_task_only():
    scores = np.array([[0.0, 10.0], [1.0, 11.0], [2.0, 12.0]])  # [R=3, K=2]
    draws = stats.stratified_draws(scores, 500, np.random.default_rng(0))
    assert draws.shape == (500, 3, 2)
    assert set(np.unique(draws[:, :, 0])) <= {0.0, 1.0, 2.0}
    assert set(np.unique(draws[:, :, 1])) <= {10.0, 11.0, 12.0}
    # Independent strata: the run drawn for task 0 does not fix the run drawn for task 1.
    assert not np.all(draws[:, :, 1] - draws[:, :, 0] == 10.0)


def test_bootstrap_ci_brackets_point_and_is_reproducible():
    rng = np.random.default_rng(1)
    scores = rng.normal(size=(10, 3))
    a = stats.stratified_bootstrap_ci(scores, "iqm", reps=2000, seed=3)
    b = stats.stratified_bootstrap_ci(scores, "iqm", reps=2000, seed=3)
    assert a == b
    assert a.lower <= a.estimate <= a.upper
    assert a.estimate == pytest.approx(sps.trim_mean(scores.ravel(), 0.25))
    mean_ci = stats.stratified_bootstrap_ci(scores, "mean", reps=2000, seed=3)
    assert mean_ci.estimate == pytest.approx(scores.mean())


def test_bootstrap_ci_of_identical_runs_has_zero_width():
    scores = np.tile(np.array([[1.0, 2.0, 3.0]]), (4, 1))
    ci = stats.stratified_bootstrap_ci(scores, "mean", reps=500)
    assert ci.lower == ci.upper == pytest.approx(2.0)


def test_probability_of_improvement_hand_values():
    x = np.array([[1.0, 5.0], [3.0, 5.0]])  # task 0: P(x>y) = (0 + 1) / 2; task 1: ties -> 0.5
    y = np.array([[2.0, 5.0], [2.0, 5.0]])
    poi = stats.probability_of_improvement(x, y, reps=500)
    assert poi.estimate == pytest.approx((0.5 + 0.5) / 2)
    assert stats.probability_of_improvement(np.array([[3.0]]), np.array([[1.0], [2.0]]), reps=200).estimate == 1.0


def test_probability_of_improvement_equals_mann_whitney_u():
    rng = np.random.default_rng(2)
    x, y = rng.normal(0.3, 1, size=(7, 1)), rng.normal(0, 1, size=(5, 1))
    u = sps.mannwhitneyu(x[:, 0], y[:, 0]).statistic
    assert stats.probability_of_improvement(x, y, reps=200).estimate == pytest.approx(u / (7 * 5))
    # P(X>Y) + P(Y>X) = 1 for continuous scores.
    assert (stats.probability_of_improvement(x, y, reps=200).estimate
            + stats.probability_of_improvement(y, x, reps=200).estimate) == pytest.approx(1.0)


def test_probability_of_improvement_rejects_mismatched_tasks():
    with pytest.raises(ValueError, match="same tasks"):
        stats.probability_of_improvement(np.zeros((2, 2)), np.zeros((2, 3)))


def test_bootstrap_mean_ci_per_point():
    v = np.array([[0.0, 1.0], [2.0, 1.0]])
    lo, hi = stats.bootstrap_mean_ci(v, reps=2000)
    assert lo[0] == pytest.approx(0.0) and hi[0] == pytest.approx(2.0)  # draws are {0, 1, 2}
    assert lo[1] == hi[1] == 1.0


def test_optimality_gap_hand_values_and_bootstrap_aggregate():
    wins = np.array([[1.0, 0.5], [0.25, 1.0]])
    assert stats.optimality_gap(wins) == pytest.approx(1 - (1 + 0.5 + 0.25 + 1) / 4)
    assert stats.optimality_gap(np.array([2.0, 0.0]), gamma=1.0) == pytest.approx(0.5)  # scores above gamma clip
    ci = stats.stratified_bootstrap_ci(wins, "optimality_gap", reps=500)
    assert ci.estimate == pytest.approx(stats.optimality_gap(wins)) and ci.lower <= ci.estimate <= ci.upper


def test_probability_of_improvement_in_chunks_equals_one_pass():
    # 20 x 20 runs over 6 tasks gives chunks of 833 reps: the chunked CI is the one of a single pass.
    rng = np.random.default_rng(3)
    x, y = rng.normal(0.3, 1, (20, 6)), rng.normal(0, 1, (20, 6))
    got = stats.probability_of_improvement(x, y, reps=2_000, seed=5, unit="task")
    gen = np.random.default_rng(5)
    xd, yd = stats.stratified_draws(x, 2_000, gen), stats.stratified_draws(y, 2_000, gen)
    values = stats._poi(xd, yd)
    assert [got.lower, got.upper] == pytest.approx(np.quantile(values, [0.025, 0.975]), rel=1e-12)


def test_model_draws_keep_each_models_row_whole():
    scores = np.array([[1.0, 10.0], [2.0, 20.0], [3.0, 30.0]])
    draws = stats.model_draws(scores, 400, np.random.default_rng(0))
    assert draws.shape == (400, 3, 2)
    assert np.all(draws[..., 1] == 10 * draws[..., 0])  # a draw never pairs one model's task 1 with another's task 2
    assert set(np.unique(draws[..., 0])) == {1.0, 2.0, 3.0}
    with pytest.raises(ValueError, match="unit must be one of"):
        stats.bootstrap_ci(scores, unit="seed")


def test_model_bootstrap_is_wider_than_the_stratified_one_on_correlated_tasks():
    # One model good on every task, one bad: resampling within tasks mixes them and narrows the CI.
    rng = np.random.default_rng(1)
    skill = rng.normal(size=(4, 1))
    scores = skill + 0.05 * rng.normal(size=(4, 6))
    model = stats.bootstrap_ci(scores, "mean", reps=4000, unit="model")
    task = stats.bootstrap_ci(scores, "mean", reps=4000, unit="task")
    assert model.estimate == task.estimate
    assert (model.upper - model.lower) > 1.5 * (task.upper - task.lower)


def test_permutation_p_value_by_hand_and_its_floor():
    x, y = np.array([[3.0, 3.0], [4.0, 4.0]]), np.array([[1.0, 1.0], [2.0, 2.0]])
    # x holds the two best models: of the C(4, 2) = 6 splits only this one gives P = 1.
    assert stats.permutation_p_value(x, y) == pytest.approx(1 / 6)
    assert stats.permutation_p_value(y, x) == pytest.approx(1.0)
    # 2 vs 4 models: the smallest p any data can give is 1 / C(6, 2) = 1/15.
    best = np.array([[9.0], [8.0]])
    assert stats.permutation_p_value(best, np.array([[1.0], [2.0], [3.0], [4.0]])) == pytest.approx(1 / 15)
    # Identical models: every split ties the observed P = 0.5, so p = 1.
    same = np.ones((3, 2))
    assert stats.permutation_p_value(same, same) == 1.0
    # Beyond max_exact splits it samples: close to the exact value.
    a, b = np.arange(8.0)[:, None] + 0.5, np.arange(8.0)[:, None]
    exact = stats.permutation_p_value(a, b)
    assert abs(stats.permutation_p_value(a, b, max_exact=100, seed=3) - exact) < 0.15
