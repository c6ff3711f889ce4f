"""The package's shape: no module imports another that imports it back, the run folder is the
lowest layer of the run's files, and no two modules have names that differ by an inflection."""

import ast
import itertools
from pathlib import Path

from tests.conftest import ROOT

PACKAGE = ROOT / "migration"
# Endings that make a near-twin of a name: record / records / recorder / recording.
INFLECTIONS = ("s", "es", "er", "ers", "ing", "ings", "ed", "ion", "ions", "or", "ors")


def module_names() -> dict[str, Path]:
    """Every module of the package by dotted name (a package by its ``__init__``)."""
    names = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        names[".".join(parts)] = path
    return names


def imported_modules(path: Path, name: str, modules: dict[str, Path]) -> set[str]:
    """The package's modules that ``path`` imports anywhere: at the top, inside functions and
    under ``TYPE_CHECKING`` alike."""
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]

    def known(dotted: str) -> str | None:
        while dotted and dotted not in modules:
            dotted = dotted.rpartition(".")[0]
        return dotted or None

    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(known(alias.name) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            for alias in node.names:
                full = f"{base}.{alias.name}"
                found.add(full if full in modules else known(base))
    return {m for m in found if m and m != name}


def import_graph() -> dict[str, set[str]]:
    modules = module_names()
    return {name: imported_modules(path, name, modules) for name, path in modules.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for other in graph[node]:
            if other not in index:
                visit(other)
                low[node] = min(low[node], low[other])
            elif other in on_stack:
                low[node] = min(low[node], index[other])
        if low[node] == index[node]:
            component = []
            while True:
                other = stack.pop()
                on_stack.discard(other)
                component.append(other)
                if other == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in graph:
        if node not in index:
            visit(node)
    return found


def test_no_module_imports_one_that_imports_it_back():
    assert cycles(import_graph()) == []


def test_the_cycle_finder_finds_a_loop():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_imports_inside_functions_and_under_type_checking_count(tmp_path):
    path = tmp_path / "m.py"
    path.write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from migration.x import A\n"
        "def f():\n    from migration import y\n"
    )
    modules = {"migration.x": path, "migration.y": path, "migration.m": path}
    assert imported_modules(path, "migration.m", modules) == {"migration.x", "migration.y"}


def test_the_run_folder_builds_nothing_and_knows_no_file_format():
    """The layout and the lock only: below the logs, the checkpoint format, the builders."""
    assert import_graph()["migration.run_folder"] <= {"migration.atomic", "migration.checks"}


def test_the_checkpoint_format_knows_no_run_folder_and_no_network():
    assert import_graph()["migration.checkpoint"] <= {"migration.atomic", "migration.checks"}


def test_the_flows_know_nothing_of_learning():
    graph = import_graph()
    physics = [name for name in graph if name.startswith("migration.flows")]
    outside = {
        f"{name} -> {other}"
        for name in physics
        for other in graph[name]
        if not other.startswith("migration.flows")
        and other not in ("migration", "migration.atomic", "migration.checks")
    }
    assert not outside, outside


def near_twins(names: list[str]) -> list[tuple[str, str]]:
    """Pairs of names where one is the other with an inflection (:data:`INFLECTIONS`)."""
    return [
        (a, b)
        for a, b in itertools.permutations(sorted(set(names)), 2)
        if b.startswith(a) and b[len(a) :] in INFLECTIONS
    ]


def test_no_two_modules_differ_by_an_inflection():
    names = [name.rpartition(".")[2] for name in module_names()]
    tests = [path.stem.removeprefix("test_") for path in (ROOT / "tests").rglob("test_*.py")]
    assert near_twins(names) == [] and near_twins(tests) == []


def test_the_near_twin_check_sees_the_names_it_forbids():
    assert near_twins(["record", "recorder", "recording", "sac", "sac_update"]) == [
        ("record", "recorder"),
        ("record", "recording"),
    ]


def test_the_readme_is_a_front_door_and_the_benchmark_page_a_record():
    assert len((ROOT / "README.md").read_text().splitlines()) <= 120
    assert len((ROOT / "docs" / "benchmarks.md").read_text().splitlines()) < 400
    assert not (ROOT / "docs" / "benchmarks-history.md").exists()
