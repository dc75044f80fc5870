"""The layer table of docs/ARCHITECTURE.md ("Layers: who may import whom") as a test: no module imports what its
row says it must not, counting every import (top level, inside functions, type-only), as tests/test_import_graph.py
parses them. The rules below are the table's rows; a test keeps the two in step."""

from __future__ import annotations

import ast
import re

from test_import_graph import PACKAGE_DIR, discover, import_edges

ROOT = PACKAGE_DIR.parent
DOC = ROOT / "docs" / "ARCHITECTURE.md"

# Row of the table (its first column, as written there) -> (the modules it covers, the prefixes they must not import).
RULES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "trama_cli/cli/": (("trama_cli.cli",), ()),  # nothing imports cli/: checked below for every other module
    "trama_cli/api.py": (("trama_cli.api",), ("trama_cli.cli", "trama_cli.sweep")),
    "trama_cli/sweep/": (("trama_cli.sweep",), ("trama_cli.cli",)),
    "trama_cli/learn/experiment.py": (("trama_cli.learn.experiment",), ("trama_cli.cli", "trama_cli.sweep")),
    "trama_cli/analysis/": (("trama_cli.analysis",), ("trama_cli.learn.experiment", "trama_cli.cli", "trama_cli.sweep")),
    "trama_cli/learn/": (("trama_cli.learn",), ("trama_cli.cli", "trama_cli.sweep", "trama_cli.analysis")),
    "trama_cli/baselines/": (("trama_cli.baselines",), ("trama_cli.cli", "trama_cli.sweep", "trama_cli.analysis")),
    "trama_cli/methods/": (("trama_cli.methods",), ("trama_cli.cli", "trama_cli.sweep", "trama_cli.analysis",
                                                  "trama_cli.learn.loop", "trama_cli.learn.experiment")),
    "trama_cli/trama/": (("trama_cli.trama",), ("trama_cli.learn", "trama_cli.analysis")),
    "trama_cli/nets/": (("trama_cli.nets",), ("trama_cli.learn", "trama_cli.trama", "trama_cli.config")),
    "trama_cli/envs/": (("trama_cli.envs",), ("trama_cli.learn", "trama_cli.trama")),
    "trama_cli/envs/compat/": (("trama_cli.envs.compat",), ("trama_cli.learn", "trama_cli.trama", "trama_cli.nets")),
    "trama_cli/config.py": (("trama_cli.config",), ("trama_cli.envs", "trama_cli.learn")),
    "trama_cli/tasks.py": (("trama_cli.tasks",), ("trama_cli.envs",)),
}
EXEMPT = {"trama_cli.learn.experiment"}  # the learn/ row says "(but experiment.py)": it has its own row


def within(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


def violations(edges: set[tuple[str, str]]) -> list[str]:
    out = []
    for row, (subjects, forbidden) in RULES.items():
        for importer, target in sorted(edges):
            if not any(within(importer, s) for s in subjects) or (row == "trama_cli/learn/" and importer in EXEMPT):
                continue
            # a more specific row (envs/compat under envs/) decides for its own modules
            if any(within(importer, s) and len(s) > max(len(x) for x in subjects if within(importer, x))
                   for r, (ss, _) in RULES.items() if r != row for s in ss):
                continue
            bad = [f for f in forbidden if within(target, f) and not within(target, importer.rsplit(".", 1)[0])]
            if bad:
                out.append(f"{importer} imports {target} ({row} must not import {bad[0]})")
    for importer, target in sorted(edges):  # nothing but cli/ itself imports cli/
        if within(target, "trama_cli.cli") and not within(importer, "trama_cli.cli"):
            out.append(f"{importer} imports {target} (nothing imports cli/)")
    return out


def test_no_module_imports_what_its_layer_must_not():
    found = violations(import_edges(discover(PACKAGE_DIR)))
    assert found == [], "\n".join(found)


def test_config_imports_no_torch():
    tree = ast.parse((PACKAGE_DIR / "config.py").read_text())
    names = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    names |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert "torch" not in names


def test_a_back_up_import_fails_the_check():
    edges = import_edges(discover(PACKAGE_DIR))
    for extra in [("trama_cli.trama.clustering", "trama_cli.learn.loop"),  # an algorithm reaching into the loop
                  ("trama_cli.nets.agent", "trama_cli.config"),
                  ("trama_cli.learn.loop", "trama_cli.analysis.stats"),
                  ("trama_cli.envs.sim.env", "trama_cli.cli.common")]:
        found = violations(edges | {extra})
        assert len(found) >= 1 and any(extra[0] in f and extra[1] in f for f in found), extra


def test_the_rules_are_the_tables_rows():
    text = DOC.read_text()
    table = text.split("| layer | may import | must not import |", 1)[1].split("\n\n", 1)[0]
    rows = set()
    for line in table.strip().splitlines()[1:]:
        subject = re.sub(r"\([^)]*\)", "", line.split("|")[1])  # parentheses qualify a row, they name no row
        rows |= set(re.findall(r"`([^`]+)`", subject))
    assert rows == set(RULES), f"docs/ARCHITECTURE.md rows {sorted(rows)} vs the test's {sorted(RULES)}"
