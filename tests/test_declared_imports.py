"""Every third-party module the package imports is a declared dependency (pyproject.toml), statically.

A module imported at a module's top level runs on the base install, so its distribution must be a base
dependency; one imported inside a function (an optional path) may instead belong to a declared extra. The
tests' own imports must be base or [dev] dependencies. The map module -> distribution comes from the
installed environment (importlib.metadata); a module that is not installed must be named like a declared
requirement (smacv2, smac, wandb: extras that CI does not install)."""

from __future__ import annotations

import ast
import re
import sys
import tomllib
from importlib.metadata import packages_distributions
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


# Modules that exist only for an extra: loaded on demand (never imported at module level by the package), they
# may import that extra's packages at their top. Their own first line checks for it (envs/compat/require).
OPTIONAL_MODULES = {
    "trama_cli/envs/compat/pettingzoo.py": "pettingzoo",
    "trama_cli/envs/compat/torchrl.py": "torchrl",
    "trama_cli/envs/compat/benchmarl.py": "benchmarl",
}
# What an extra's packages bring along that the module imports by name (gymnasium comes with pettingzoo).
EXTRA_COMPANIONS = {"pettingzoo": {"gymnasium"}}


def local_modules() -> set[str]:
    """Our own modules: the package and every script or helper module of the repository (tests import
    tests/ helpers and benchmarks/ scripts by name)."""
    skip = {".venv", ".git", "build"}
    names = {p.stem for p in ROOT.rglob("*.py") if not skip & set(p.relative_to(ROOT).parts)}
    return names | {"trama_cli", "tests"}


def normalise(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def requirement_name(requirement: str) -> str:
    match = re.match(r"\s*([A-Za-z0-9][A-Za-z0-9._-]*)", requirement)
    assert match, f"unparseable requirement {requirement!r}"
    return normalise(match.group(1))


def declared(pyproject: Path) -> tuple[set[str], dict[str, set[str]]]:
    """(base dependency names, extra -> names), normalised."""
    project = tomllib.loads(pyproject.read_text())["project"]
    base = {requirement_name(r) for r in project.get("dependencies", [])}
    extras = {e: {requirement_name(r) for r in reqs} for e, reqs in project.get("optional-dependencies", {}).items()}
    return base, extras


def imports(path: Path) -> list[tuple[str, bool, int]]:
    """(top-level module, imported at module level, line) for every absolute import of a file, type-only
    imports included (they run under a type checker, and a TYPE_CHECKING block is top-level code)."""
    out: list[tuple[str, bool, int]] = []

    def visit(node: ast.AST, top: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.Import):
                out.extend((a.name.split(".")[0], top, child.lineno) for a in child.names)
            elif isinstance(child, ast.ImportFrom) and child.level == 0 and child.module:
                out.append((child.module.split(".")[0], top, child.lineno))
            inside = isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            visit(child, top and not inside)

    visit(ast.parse(path.read_text(), filename=str(path)), True)
    return out


def undeclared(tree: Path, pyproject: Path, *, top_level_extras: tuple[str, ...] = ()) -> list[str]:
    """One line per import of `tree`'s .py files that no declared dependency provides: a module-level import
    needs a base dependency (or one of `top_level_extras`, the tests' [dev]); an import inside a function,
    an optional path, a base dependency or any extra's."""
    base, extras = declared(pyproject)
    every_extra = set().union(*extras.values()) if extras else set()
    top_allowed = base.union(*(extras[e] for e in top_level_extras))
    top_where = " or ".join(["base", *(f"[{e}]" for e in top_level_extras)])
    installed = {m: {normalise(d) for d in ds} for m, ds in packages_distributions().items()}
    own = local_modules()
    problems = []
    for path in sorted(tree.rglob("*.py")):
        for module, top, line in imports(path):
            if module in sys.stdlib_module_names or module in own or module == "__future__":
                continue
            dists = installed.get(module, {normalise(module)})
            extra = OPTIONAL_MODULES.get(path.relative_to(tree.parent).as_posix())
            if top and extra is not None:
                allowed = base | extras.get(extra, set()) | EXTRA_COMPANIONS.get(extra, set())
                where = f"a base or [{extra}] dependency"
            elif top:
                allowed, where = top_allowed, f"a {top_where} dependency (imported at module level)"
            else:
                allowed, where = base | every_extra, "a base dependency or in an extra"
            if not dists & allowed:
                problems.append(f"{path.relative_to(tree.parent)}:{line}: {module} ({'/'.join(sorted(dists))}) is not {where}")
    return problems


def test_every_package_import_is_declared() -> None:
    assert undeclared(ROOT / "trama_cli", ROOT / "pyproject.toml") == []


def test_optional_modules_are_declared_extras_and_only_imported_lazily() -> None:
    _, extras = declared(ROOT / "pyproject.toml")
    assert set(OPTIONAL_MODULES.values()) <= set(extras)
    dotted = {m.removesuffix(".py").replace("/", ".") for m in OPTIONAL_MODULES}
    for path in sorted((ROOT / "trama_cli").rglob("*.py")):
        if path.relative_to(ROOT).as_posix() in OPTIONAL_MODULES:
            continue  # one optional module may build on another (BenchMARL's task on the TorchRL env)
        tree = ast.parse(path.read_text())
        for node in tree.body:  # module level only: a function may import them when called
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module] if isinstance(node, ast.ImportFrom) and node.module else [])
            assert not set(names) & dotted, f"{path}: imports an optional module at module level"


def test_every_test_import_is_a_base_or_dev_dependency() -> None:
    assert undeclared(ROOT / "tests", ROOT / "pyproject.toml", top_level_extras=("dev",)) == []


def _copy_with(tmp_path: Path, source: str, name: str = "stray.py") -> Path:
    pkg = tmp_path / "trama_cli"
    pkg.mkdir()
    (pkg / name).write_text(source)
    (tmp_path / "pyproject.toml").write_text((ROOT / "pyproject.toml").read_text())
    return pkg


@pytest.mark.parametrize(
    ("source", "culprit"),
    [
        ("import click\n", "click"),  # typer no longer brings it; ray ([dev]) does, which hid it
        ("from networkx import DiGraph\n", "networkx"),  # a [dev] package on the base path
        ("import ray\n", "ray"),  # an extra's package imported at module level
        ("def f():\n    import not_a_real_module_xyz\n", "not_a_real_module_xyz"),
    ],
)
def test_the_check_fails_on_an_undeclared_import(tmp_path: Path, source: str, culprit: str) -> None:
    pkg = _copy_with(tmp_path, source)
    problems = undeclared(pkg, tmp_path / "pyproject.toml")
    assert len(problems) == 1 and f": {culprit} (" in problems[0]


def test_an_extra_imported_inside_a_function_and_stdlib_pass(tmp_path: Path) -> None:
    pkg = _copy_with(tmp_path, "import json\nimport torch\n\ndef f():\n    import ray\n    import smacv2\n")
    assert undeclared(pkg, tmp_path / "pyproject.toml") == []
