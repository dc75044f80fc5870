"""The forced-class matrix from hand-made eval rows: mapping, wins against chance, gaps, files."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from trama_cli.analysis.forced_class import forced_class_matrix, model_summary, write_forced_class_report


def rows(run_id: str, mode: str | None, combo: str, returns: list[float], classifier: list[int] | None = None):
    label = "trama" if mode is None else f"trama ({mode} class)"
    frame = pd.DataFrame({"label": label, "run_id": run_id, "task": "surcomb4", "task_label": combo,
                          "return": returns, "won": 0})
    if classifier is not None:
        frame["classifier_class"] = classifier
    if mode is not None:
        frame["class_input"] = mode
    return frame


@pytest.fixture
def episodes() -> pd.DataFrame:
    # Model A maps combination X to class 1 (2 of 3 episodes) and Y to class 0; forcing class 1 on X returns 3,
    # class 0 returns 1; on Y class 0 returns 2, class 1 returns 2 (a tie). Model B maps X to 0 and Y to 0
    # (tie 1-1 goes to the lowest class); on X class 0 returns 0, class 1 returns 4; on Y 0 -> 5, 1 -> 1.
    parts = [
        rows("A", None, "X", [1, 1, 1], [1, 1, 0]), rows("A", None, "Y", [1, 1], [0, 0]),
        rows("A", "fixed-0", "X", [1, 1]), rows("A", "fixed-1", "X", [3, 3]),
        rows("A", "fixed-0", "Y", [2]), rows("A", "fixed-1", "Y", [2]),
        rows("B", None, "X", [1, 1], [0, 0]), rows("B", None, "Y", [1, 1], [1, 0]),
        rows("B", "fixed-0", "X", [0]), rows("B", "fixed-1", "X", [4]),
        rows("B", "fixed-0", "Y", [5, 5]), rows("B", "fixed-1", "Y", [1, 1]),
        rows("A", "random", "X", [9.0]),  # another ablation: not part of the matrix
    ]
    return pd.concat(parts, ignore_index=True)


def test_matrix_maps_each_combination_to_its_majority_f_psi_class(episodes):
    m = forced_class_matrix(episodes).set_index(["run_id", "task_label", "forced_class"])
    assert len(m) == 8 and set(m["label"]) == {"trama"}
    assert m.loc[("A", "X", 1), "return_mean"] == 3 and m.loc[("A", "X", 1), "is_mapped"]
    assert m.loc[("A", "X", 0), "mapped_class"] == 1 and not m.loc[("A", "X", 0), "is_mapped"]
    assert m.loc[("B", "Y", 0), "mapped_class"] == 0  # a 1-1 tie goes to the lower class
    assert m.loc[("A", "Y", 0), "episodes"] == 1


def test_summary_counts_wins_against_chance_and_the_gap(episodes):
    s = model_summary(forced_class_matrix(episodes)).set_index("run_id")
    # A: X won by its mapped class 1; Y tied 2 = 2, half a win. B: X lost (class 1 gives 4), Y won.
    assert s.loc["A", "mapped_wins"] == 1.5 and s.loc["B", "mapped_wins"] == 1.0
    assert s.loc["A", "mapped_win_share"] == 0.75 and s.loc["A", "chance"] == 0.5
    assert s.loc["A", "gap_mapped_minus_others"] == pytest.approx(((3 - 1) + (2 - 2)) / 2)
    assert s.loc["B", "gap_mapped_minus_others"] == pytest.approx(((0 - 4) + (5 - 1)) / 2)
    pooled = s.loc["all"]
    assert pooled["combinations"] == 4 and pooled["mapped_wins"] == 2.5 and pooled["mapped_win_share"] == 0.625
    assert pooled["gap_mapped_minus_others"] == pytest.approx(0.5)


def test_report_files_and_none_without_fixed_rows(episodes, tmp_path):
    paths = write_forced_class_report(episodes, tmp_path / "out")
    assert [p.name for p in paths] == ["forced_class_matrix.csv", "forced_class_summary.csv", "forced_class_summary.md",
                                       "forced_class.png"]
    assert all(p.stat().st_size > 0 for p in paths)
    assert "| trama | all | 2 | 4 | 2.5 | 0.62 | 0.50 | +0.500 |" in (tmp_path / "out" / "forced_class_summary.md").read_text()
    plain = episodes[episodes["class_input"].isna()]
    assert write_forced_class_report(plain, tmp_path / "none") == [] and not (tmp_path / "none").exists()
    assert np.isnan(pd.read_csv(paths[1])["mapped_win_share"]).sum() == 0


def test_the_paired_gap_compares_the_classes_on_the_same_episodes(episodes):
    from trama_cli.analysis.forced_class import paired_gaps

    # Model A's forced-class episodes, numbered as ood-eval numbers them: each index is one start, played once
    # per class. X (mapped 1): episodes 0 and 1 return 1 under class 0 and 3 under class 1; Y (mapped 0): 2 and 2.
    a = episodes[(episodes["run_id"] == "A") & episodes["class_input"].fillna("").str.startswith("fixed")].copy()
    a["seed"] = 0
    a["episode"] = a.groupby("class_input").cumcount()
    b = episodes[(episodes["run_id"] == "B") & episodes["class_input"].fillna("").str.startswith("fixed")]
    played = pd.concat([episodes[episodes["class_input"].isna()], a, b], ignore_index=True)
    gaps = paired_gaps(played).sort_values("episode")
    assert gaps["gap"].tolist() == [2.0, 2.0, 0.0]
    s = model_summary(forced_class_matrix(played), played).set_index("run_id")
    assert s.loc["A", "gap_paired"] == pytest.approx(4 / 3) and s.loc["A", "paired_episodes"] == 3
    assert 0.0 <= s.loc["A", "gap_paired_lower"] <= 4 / 3 <= s.loc["A", "gap_paired_upper"] <= 2.0
    assert np.isnan(s.loc["B", "gap_paired"])  # B's rows carry no episode index: nothing to pair
    assert paired_gaps(episodes).empty
