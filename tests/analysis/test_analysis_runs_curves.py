import numpy as np
import pandas as pd
import pytest

from trama_cli import schema
from trama_cli.analysis import curves
from trama_cli.analysis.max_return import max_test_return, task_max_return
from trama_cli.analysis.runs_index import find_runs, group_by_label, metric_series
from trama_cli.errors import UserError


def test_find_runs_below_a_folder_and_group_by_label(runs_root, rf):
    rf.write_run(runs_root, method="qmix", seed=1)
    rf.write_run(runs_root, method="trama", label="trama", seed=1, n_cl=4)
    rf.write_run(runs_root, method="trama", label="trama+no-init", seed=2)
    rf.write_run(runs_root, method="qmix", seed=2)
    runs = find_runs([runs_root])
    assert len(runs) == 4
    groups = group_by_label(runs)
    assert {k: sorted(r.seed for r in v) for k, v in groups.items()} == {
        "qmix": [1, 2], "trama": [1], "trama+no-init": [2]}
    trama = groups["trama"][0]
    assert trama.n_cl == 4 and groups["qmix"][0].n_cl is None
    assert trama.key == f"surcomb4/trama/{trama.run_id}"


def test_find_runs_dedupes_a_run_given_twice(runs_root, rf):
    p = rf.write_run(runs_root)
    assert len(find_runs([p, runs_root])) == 1


def test_a_config_yaml_inside_a_run_folder_is_not_another_run(runs_root, rf):
    p = rf.write_run(runs_root)
    wandb_files = p / "wandb" / "offline-run-1" / "files"  # what `--logger wandb` leaves
    wandb_files.mkdir(parents=True)
    (wandb_files / "config.yaml").write_text("wandb_version: 1\n")
    assert [r.path for r in find_runs([runs_root])] == [p]


def test_find_runs_errors(tmp_path):
    with pytest.raises(UserError, match="no run folders given"):
        find_runs([])
    with pytest.raises(UserError, match="does not exist"):
        find_runs([tmp_path / "nope"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(UserError, match="no run folders"):
        find_runs([tmp_path / "empty"])
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "config.yaml").write_text("seed: 1\n")
    with pytest.raises(UserError, match="lacks task, method"):
        find_runs([bad])


def test_label_defaults_to_method(runs_root, rf):
    p = rf.write_run(runs_root, method="qplex")
    (p / "config.yaml").write_text("task: surcomb4\nmethod: qplex\nseed: 3\n")
    assert find_runs([p])[0].label == "qplex"


def test_metric_series_sorted_and_missing_key_names_it(runs_root, rf):
    p = rf.write_run(runs_root, metrics={schema.TEST_RETURN_MEAN: ([20, 0, 10], [2.0, 0.0, 1.0])})
    run = find_runs([p])[0]
    s = metric_series(run, schema.TEST_RETURN_MEAN)
    assert s.index.tolist() == [0, 10, 20] and s.tolist() == [0.0, 1.0, 2.0]
    with pytest.raises(UserError, match="no 'cluster/preserved_ratio'"):
        metric_series(run, schema.CLUSTER_PRESERVED)


def test_align_interpolates_onto_shared_range():
    a = pd.Series([0.0, 1.0, 2.0], index=[0, 10, 20])
    b = pd.Series([0.0, 3.0], index=[5, 15])
    t, v = curves.align([a, b])
    assert t.tolist() == [5, 10, 15]
    np.testing.assert_allclose(v, [[0.5, 1.0, 1.5], [0.0, 1.5, 3.0]])


def test_aggregate_bands():
    a = pd.Series([0.0, 2.0], index=[0, 10])
    b = pd.Series([2.0, 4.0], index=[0, 10])
    std = curves.aggregate([a, b], "std")
    np.testing.assert_allclose(std.mean, [1.0, 3.0])
    np.testing.assert_allclose(std.upper - std.mean, [1.0, 1.0])  # ddof=0 std of {0, 2}
    sem = curves.aggregate([a, b], "sem")
    np.testing.assert_allclose(sem.upper - sem.mean, [1.0, 1.0])  # sqrt(2) / sqrt(2)
    c = pd.Series([1.0, 3.0], index=[0, 10])
    ci = curves.aggregate([a, b, c], "ci")
    assert np.all(ci.lower <= ci.mean) and np.all(ci.mean <= ci.upper) and np.all(ci.lower < ci.upper)
    two = curves.aggregate([a, b], "ci")  # below 3 runs: the mean, no CI band
    np.testing.assert_allclose(two.mean, [1.0, 3.0])
    assert np.isnan(two.lower).all() and np.isnan(two.upper).all()
    with pytest.raises(UserError, match="unknown band"):
        curves.aggregate([a], "iqr")


def test_cumulative_return_hand_values(rf):
    t = np.array([0, 50, 100])
    assert curves.cumulative_return(t, np.array([2.0, 2.0, 2.0]), 4.0) == pytest.approx(0.5)
    ts, vs = rf.ramp(100, 11, 0.0, 4.0)
    assert curves.cumulative_return(np.array(ts), np.array(vs), 4.0) == pytest.approx(0.5)
    assert curves.cumulative_return(t, np.array([4.0, 4.0, 4.0]), 4.0) == pytest.approx(1.0)
    with pytest.raises(UserError, match="at least two"):
        curves.cumulative_return(np.array([5]), np.array([1.0]), 4.0)


def test_max_test_return_by_reward_mode():
    assert max_test_return("dense", 5, []) == 20.0
    # kills_only: (5*10 + 200) * 20 / (250 + least team HP+shield); 3s2z = 3*160 + 2*150 = 780.
    assert max_test_return("kills_only", 5, [970.0, 780.0, 1150.0]) == pytest.approx(250 * 20 / 1030)
    assert max_test_return("sparse", 5, [780.0]) == pytest.approx(20 / 1030)
    with pytest.raises(UserError, match="unknown reward mode"):
        max_test_return("shaped", 5, [780.0])


def test_task_max_return_from_registry():
    # surcomb4's lightest combination is 3s2z (780 HP+shield); ood2's is 5z (5 * 150 = 750).
    assert task_max_return("surcomb4") == pytest.approx(250 * 20 / 1030)
    assert task_max_return("ood2") == pytest.approx(250 * 20 / 1000)
    assert task_max_return("p5_vs_5") == 20.0


def test_a_t_env_axis_reads_in_steps_as_people_write_them():
    from trama_cli.analysis.curves import Curve
    from trama_cli.analysis.figures import curves_figure
    from trama_cli.analysis.step_labels import step_tick

    t = np.linspace(0, 1_000_349, 11)
    curve = Curve(t, t / 1e6, t / 1e6 - 0.1, t / 1e6 + 0.1, n_runs=2, band="std")
    fig = curves_figure([[("Test return", "return", {"qmix": curve})]])
    fig.canvas.draw()
    ax = fig.axes[0]
    labels = [label.get_text() for label in ax.get_xticklabels()]
    assert "1M" in labels and "200k" in labels and "0" in labels
    assert ax.xaxis.get_offset_text().get_text() == ""  # no "1e6" under the axis
    assert (step_tick(1_500_000), step_tick(-200_000)) == ("1.5M", "")
    assert [step_tick(v) for v in (1_000_000, 1_005_000, 1_010_000)] == ["1M", "1.005M", "1.01M"]  # a narrow axis


def test_a_method_keeps_its_colour_whichever_other_groups_a_figure_shows():
    from trama_cli.analysis.figures import label_colours

    both = label_colours(["qmix", "qplex", "trama-released", "trama"])
    alone = label_colours(["trama-released", "trama"])
    assert both["trama-released"] == alone["trama-released"] and both["trama"] == alone["trama"]
    mixed = label_colours(["trama n_cl=6", "qmix", "trama n_cl=2"])
    assert mixed["qmix"] == both["qmix"] and len(set(mixed.values())) == 3  # the splits take unused colours


def test_each_run_is_smoothed_before_the_runs_are_averaged():
    from trama_cli.analysis.curves import aggregate, smoothed

    a = pd.Series([0.0, 1.0, 2.0, 3.0], index=[0, 10, 20, 30])
    b = pd.Series([0.0, 2.0, 4.0, 6.0, 20.0], index=[0, 10, 20, 30, 40])  # one test more than a
    curve = aggregate([a, b], "std", smooth=3)
    # At t_env 30, b's window reaches its test at 40, which the shared range [0, 30] leaves out.
    assert curve.mean[-1] == pytest.approx(((2.0 + 3.0) / 2 + (4.0 + 6.0 + 20.0) / 3) / 2)
    assert curve.smooth == 3 and list(smoothed(a, 1)) == list(a)
    with pytest.raises(UserError, match="odd number"):
        smoothed(a, 4)


def test_every_method_and_released_label_has_a_colour_of_its_own():
    from trama_cli.analysis.figures import fixed_colours
    from trama_cli.methods import method_names

    colours = fixed_colours()
    assert set(method_names()) <= set(colours)  # no method waits for "the next free" colour
    assert len(set(colours.values())) == len(colours)
