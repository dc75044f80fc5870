"""Our tables beside the paper's numbers: RESULTS_DIR/tables/beside_paper.md, from RESULTS_DIR/tables/*.csv and
the paper_numbers.csv next to this file.

paper_numbers.csv holds the paper's "Return of OOD tests" and "Win-rate of OOD tests" tables (4 models x 50
episodes per method, StarCraft II, the paper's training budget) and its prediction-accuracy rows for SurComb4 at
t_env = 1M and 3M (its appendix tables). Ours come from the simulator at the budget named. Standard library
only, so any python3 runs it.
Usage: python3 beside_paper.py [RESULTS_DIR] [--tables DIR] [--budget 1M|3M]
  RESULTS_DIR: default this file's folder; --tables: where our tables are and beside_paper.md goes (default
  RESULTS_DIR/tables); --budget: our runs' budget, which picks the paper's accuracy row (default 1M).
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

PAPER_METHOD = {"trama": "TRAMA", "qmix": "QMIX", "qplex": "QPLEX", "emc": "EMC"}
TABLES = [("return", "ood_return.csv", "Return"), ("win_rate", "ood_win_rate.csv", "Win rate")]
BUDGETS = ("1M", "3M")  # the t_env of the paper's accuracy tables we set ours beside (it has 5M too)


def read(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def paper_method(label: str) -> str | None:
    """Our group label -> the paper's column: trama-released / trama-paper both set beside TRAMA."""
    head = label.split()[0].split("-")[0].lower()
    return head if head in PAPER_METHOD else None


def accuracy_label(row: str, only: str = "trama") -> str | None:
    """The TRAMA label of a prediction-accuracy row of surcomb4; a row of "surcomb4" alone comes from the only
    TRAMA label there is, `only`."""
    if row == "surcomb4":
        return only
    if row.startswith("surcomb4 (") and row.endswith(")"):
        return row[len("surcomb4 ("):-1]
    return None


def cell(mean: str, spread: str, n: str) -> str:
    text = f"{float(mean):.3f}"
    if n and int(float(n)) > 1:
        text += f" ± {float(spread):.3f}"
    return f"{text} (n={int(float(n))})" if n else text


def ours_vs_paper(ours: list[dict[str, str]], paper: list[dict[str, str]], table: str, rows: list[str],
                  title: str, first: str = "task") -> list[str]:
    labels = list(dict.fromkeys(r["column"] for r in ours))
    ours_at = {(r["row"], r["column"]): r for r in ours}
    paper_at = {(r["row"], r["method"]): r for r in paper if r["table"] == table}
    head = [first]
    for label in labels:
        head.append(f"{label} (ours)")
        method = paper_method(label)
        if method is not None:
            head.append(f"{PAPER_METHOD[method]} (paper)")
    lines = [f"**{title}**", "", "| " + " | ".join(head) + " |", "|---" + "|:-:" * (len(head) - 1) + "|"]
    for row in rows:
        cells = [row]
        for label in labels:
            r = ours_at.get((row, label))
            cells.append(cell(r["mean"], r["spread"], r["n"]) if r else "-")
            method = paper_method(label)
            if method is not None:
                p = paper_at.get((row, method))
                cells.append(f"{float(p['mean']):.3f} ± {float(p['std']):.3f}" if p else "-")
        lines.append("| " + " | ".join(cells) + " |")
    return lines + [""]


def main(results: Path, tables: Path | None = None, budget: str = "1M") -> Path:
    if budget not in BUDGETS:
        raise ValueError(f"the budget must be one of {', '.join(BUDGETS)}, got {budget!r}")
    paper = read(Path(__file__).resolve().parent / "paper_numbers.csv")
    tables = results / "tables" if tables is None else tables
    out = [f"# Ours (simulator, {budget} env steps) beside the paper's (StarCraft II, 5M-class budget)", "",
           "Ours: mean ± std across models (n = models, 50 greedy episodes each); the paper: mean ± std across "
           "its 4 models. Simulator numbers are not StarCraft II numbers; see README.md for what can and cannot "
           "be read from this.", ""]
    for table, name, title in TABLES:
        if (tables / name).is_file():
            ours = read(tables / name)
            rows = list(dict.fromkeys(r["row"] for r in ours))
            out += ours_vs_paper(ours, paper, table, rows, f"{title} of OOD tests")
    # `trama table prediction-accuracy --t-env BUDGET` names its file by the t_env it used (the logged one
    # nearest to the budget): the budget's own file, else whichever it wrote (shorter runs, as in the tests).
    exact = tables / f"prediction_accuracy_{budget}.csv"
    accuracy = [exact] if exact.is_file() else sorted(tables.glob("prediction_accuracy_*.csv"))
    if accuracy:
        # rows: t_episode; a column per label, named by the t_env its values come from. The table's rows are
        # "surcomb4" for one TRAMA label and "surcomb4 (LABEL)" for several.
        at = read(accuracy[-1])
        returns = read(tables / "ood_return.csv") if (tables / "ood_return.csv").is_file() else []
        trama = [c for c in dict.fromkeys(r["column"] for r in returns) if paper_method(c) == "trama"]
        only = trama[0] if len(trama) == 1 else "trama"
        ours = [dict(r, row=r["column"], column=f"{label} " + r["table"].split("(")[-1].rstrip(")"))
                for r in at for label in [accuracy_label(r["row"], only)] if label is not None]
        rows = list(dict.fromkeys(r["row"] for r in ours))
        out += ours_vs_paper(ours, paper, f"prediction_accuracy_{budget}", rows,
                             f"Accuracy of trajectory class prediction on surcomb4 (paper: SurComb4 at t_env = {budget})",
                             first="t_episode")
    path = tables / "beside_paper.md"
    tmp = path.with_suffix(".md.tmp")
    tmp.write_text("\n".join(out))
    tmp.replace(path)
    return path


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="our tables beside the paper's numbers")
    parser.add_argument("results", nargs="?", type=Path, default=Path(__file__).resolve().parent)
    parser.add_argument("--tables", type=Path, default=None)
    parser.add_argument("--budget", default="1M")
    args = parser.parse_args()
    if args.budget not in BUDGETS:
        parser.error(f"--budget must be one of {', '.join(BUDGETS)}, got {args.budget!r}")  # exit code 2
    print(f"wrote {main(args.results, args.tables, args.budget)}")
