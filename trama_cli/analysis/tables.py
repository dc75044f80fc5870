"""The paper's tables as data, written as CSV, Markdown and LaTeX; the best cell per row is marked *.

A `Table` holds one `Cell` (mean, spread, n) per (row, column). Every writer states the statistic the
table shows (`Table.statistic`), e.g. "mean ± std across 4 models (50 episodes each)".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from trama_cli.analysis.outputs import write_text_atomic


def counted(low: int, high: int, noun: str) -> str:
    """"1 model", "3 models", "2-3 models": a count (or range of counts) with its noun in the right number."""
    if low == high:
        return f"{low} {noun}" if low == 1 else f"{low} {noun}s"
    return f"{low}-{high} {noun}s"


@dataclass(frozen=True)
class Cell:
    mean: float
    spread: float = float("nan")  # std (or another stated spread); NaN = show the mean alone
    n: int = 0  # how many values (runs/models) went into it
    note: str = ""  # shown after the number, or instead of it when there is none (why a cell is empty)


@dataclass
class Table:
    """rows x columns of cells. best: "max", "min" or None (which mean per row earns the * mark)."""

    title: str
    statistic: str
    rows: list[str]
    columns: list[str]
    cells: dict[tuple[str, str], Cell] = field(default_factory=dict)
    best: str | None = "max"
    digits: int = 3
    row_header: str = ""

    def best_columns(self, row: str) -> set[str]:
        """Columns holding the row's best mean as printed (`digits` places): means that print the same all
        get the mark, so a reader never sees two equal numbers with one starred. None if fewer than two
        values compete."""
        if self.best is None:
            return set()
        means = {c: self.cells[(row, c)].mean for c in self.columns if (row, c) in self.cells}
        shown = {c: float(f"{m:.{self.digits}f}") for c, m in means.items() if not math.isnan(m)}  # -0.000 == 0.000
        if len(shown) < 2:
            return set()
        target = max(shown.values()) if self.best == "max" else min(shown.values())
        return {c for c, m in shown.items() if m == target}

    def best_note(self) -> str:
        if self.best is None:
            return ""
        return "; * = highest per row" if self.best == "max" else "; * = lowest per row"

    def text(self, row: str, col: str, *, latex: bool = False) -> str:
        cell = self.cells.get((row, col))
        if cell is None or math.isnan(cell.mean):
            return f"- ({cell.note})" if cell is not None and cell.note else "-"
        mean = f"{cell.mean:.{self.digits}f}"
        if col in self.best_columns(row):
            mean = f"$\\boldsymbol{{{mean}}}^*$" if latex else f"**{mean}**\\*"
        if not (math.isnan(cell.spread) or cell.n == 1):  # one value has no spread to show (not a spread of 0)
            pm = "$\\pm$" if latex else "±"
            mean = f"{mean}{pm}{cell.spread:.{self.digits}f}"
        return f"{mean} ({cell.note})" if cell.note else mean

    def to_frame(self) -> pd.DataFrame:
        """Long numeric form: row, column, mean, spread, n, best, note (the CSV behind the table)."""
        records = []
        for r in self.rows:
            best = self.best_columns(r)
            for c in self.columns:
                cell = self.cells.get((r, c), Cell(float("nan")))
                records.append({"row": r, "column": c, "mean": cell.mean, "spread": cell.spread, "n": cell.n,
                                "best": c in best, "note": cell.note})
        df = pd.DataFrame.from_records(records, columns=["row", "column", "mean", "spread", "n", "best", "note"])
        df.insert(0, "statistic", self.statistic)
        df.insert(0, "table", self.title)
        return df

    def to_markdown(self) -> str:
        def esc(s: str) -> str:  # a unit combination such as "3s2z|surrounded" must not split its cell
            return s.replace("|", "\\|")

        head = [esc(h) for h in [self.row_header, *self.columns]]
        lines = [f"**{self.title}** — {self.statistic}{self.best_note()}.", ""]
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "|".join(["---"] + [":-:"] * len(self.columns)) + "|")
        for r in self.rows:
            lines.append("| " + " | ".join([esc(r)] + [self.text(r, c) for c in self.columns]) + " |")
        return "\n".join(lines) + "\n"

    def to_latex(self) -> str:
        def esc(s: str) -> str:
            s = s.replace("\\", "\\textbackslash{}").replace("_", "\\_").replace("&", "\\&").replace("%", "\\%")
            s = s.replace("|", "\\textbar{}")
            return s.replace("±", "$\\pm$").replace("*", "$^*$").replace("<", "$<$").replace(">", "$>$")

        lines = [
            "\\begin{table}[!htbp]",
            "\\centering",
            f"\\caption{{{esc(self.title)} ({esc(self.statistic + self.best_note())})}}",
            "\\begin{tabular}{l" + "c" * len(self.columns) + "}",
            "\\toprule",
            " & ".join([esc(self.row_header)] + [esc(c) for c in self.columns]) + " \\\\",
            "\\midrule",
        ]
        for r in self.rows:
            lines.append(" & ".join([esc(r)] + [self.text(r, c, latex=True) for c in self.columns]) + " \\\\")
        lines += ["\\bottomrule", "\\end{tabular}", "\\end{table}"]
        return "\n".join(lines) + "\n"


def write_table(table: Table, out_dir: Path, stem: str) -> list[Path]:
    """Write <stem>.csv, <stem>.md and <stem>.tex into out_dir (atomically each); return the paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / f"{stem}.csv", out_dir / f"{stem}.md", out_dir / f"{stem}.tex"]
    write_text_atomic(paths[0], table.to_frame().to_csv(index=False))
    write_text_atomic(paths[1], table.to_markdown())
    write_text_atomic(paths[2], table.to_latex())
    return paths
