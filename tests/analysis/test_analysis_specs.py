import pytest
from hypothesis import given
from hypothesis import strategies as st

from trama_cli.analysis.specs import ID_TOKEN, parse_steps, parse_task_spec, resolve_for_run
from trama_cli.errors import UserError

KNOWN = ["surcomb4", "ood1", "ood2", "ood3", "ood4", "ood5", "MMM2"]


def test_range_expands_inclusive():
    assert parse_task_spec("ood1..ood5", KNOWN) == ["ood1", "ood2", "ood3", "ood4", "ood5"]


def test_short_range_and_list_keep_order_and_drop_duplicates():
    assert parse_task_spec("ood3,ood1..3", KNOWN) == ["ood3", "ood1", "ood2"]


def test_id_token_kept_and_case_insensitive_names_use_registry_spelling():
    assert parse_task_spec("ID, mmm2 ,OOD1", KNOWN) == [ID_TOKEN, "MMM2", "ood1"]


def test_id_resolves_per_run_without_duplicates():
    assert resolve_for_run([ID_TOKEN, "ood1", "surcomb4"], "surcomb4") == ["surcomb4", "ood1"]


@pytest.mark.parametrize(
    ("spec", "fragment"),
    [("ood9", "unknown task 'ood9'"), ("ood1..ood7", "unknown task 'ood6'"), ("ood3..ood1", "backwards"),
     ("ood1..sur2", "mixes prefixes"), ("ood1,,ood2", "empty entry"), ("", "empty entry")],
)
def test_bad_specs_raise_one_user_error(spec, fragment):
    with pytest.raises(UserError, match=fragment):
        parse_task_spec(spec, KNOWN)


def test_unknown_name_suggests_close_match():
    with pytest.raises(UserError, match="did you mean ood1"):
        parse_task_spec("odd1", KNOWN)


def test_default_known_names_come_from_the_registry():
    # The registry has ood1..ood5 and surcomb4 (ARCHITECTURE.md "Tasks").
    assert parse_task_spec("id,ood1..ood5") == [ID_TOKEN, "ood1", "ood2", "ood3", "ood4", "ood5"]


def test_parse_steps_units():
    assert parse_steps("1M, 2.5M,500k,1234") == [1_000_000, 2_500_000, 500_000, 1234]
    with pytest.raises(UserError, match="bad t_env"):
        parse_steps("1G")


@given(lo=st.integers(0, 30), width=st.integers(0, 10), short=st.booleans())
def test_range_property(lo, width, short):
    hi = lo + width
    known = [f"t{i}" for i in range(50)]
    spec = f"t{lo}..{hi}" if short else f"t{lo}..t{hi}"
    assert parse_task_spec(spec, known) == [f"t{i}" for i in range(lo, hi + 1)]


def test_ood_eval_and_the_tables_share_the_papers_row_order():
    # The paper's OOD tables: the training task first, then OOD #1..#5 in the order asked for. With runs of
    # two training tasks, `id` stands for both (sorted) at its place in the SPEC, each task once.
    import pandas as pd

    from trama_cli.analysis.ood_report import task_order
    from trama_cli.analysis.specs import table_order

    spec = [ID_TOKEN, "ood2", "ood1", "surcomb3"]
    assert table_order(spec, {"surcomb4", "surcomb3"}) == ["surcomb3", "surcomb4", "ood2", "ood1"]
    episodes = pd.DataFrame({"task": ["ood1", "surcomb4", "ood2", "surcomb3", "ood1"]})
    assert task_order(episodes, {"surcomb4", "surcomb3"}, spec) == ["surcomb3", "surcomb4", "ood2", "ood1"]
    # A task asked for but never evaluated is no row; without a SPEC: own tasks, then the rest, each sorted.
    assert task_order(episodes, {"surcomb4"}, ["ood5", ID_TOKEN]) == ["surcomb4"]
    assert task_order(episodes, {"surcomb4", "surcomb3"}) == ["surcomb3", "surcomb4", "ood1", "ood2"]


@pytest.mark.parametrize(("t", "text"), [(1_000_349, "1M"), (1_000_000, "1M"), (2_500_000, "2.5M"), (475_403, "475k"),
                                          (12_345, "12.3k"), (15_000, "15k"), (1_234, "1234"), (380, "380"),
                                          (999_600, "1M"), (999_400, "999k")])
def test_table_names_round_a_last_test_past_t_max_to_the_budget(t, text):
    from trama_cli.analysis.step_labels import format_steps

    assert format_steps(t) == text


def test_a_span_of_runs_that_all_reached_the_budget_is_the_budget():
    from trama_cli.analysis.step_labels import format_span

    assert format_span(1_000_030, 1_000_349) == "1M"
    assert format_span(100_000, 1_000_349) == "100k-1M"
