"""The package's layout rules, read from its source: sizes, layers, the one UsdSkel reader, schema tokens.

Each rule is one that ``README.md`` (Layout) states; the tests parse the modules with :mod:`ast`, so a
rule broken by new code fails here with the module and line named.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "charanim_usd"
MODULES = sorted(PACKAGE.rglob("*.py"))
MAX_MODULE_LINES = 800
MAX_FUNCTION_LINES = 120
# numpy in the middle: these packages take and return arrays and never import pxr
ARRAY_PACKAGES = ("core", "fit", "texture", "anim", "io")
# argparse and printing only: the commands call the library and never author or read USD themselves
NO_PXR_PACKAGES = (*ARRAY_PACKAGES, "commands")
# UsdSkel's skeleton and skinning queries: only the one reader runs them
SKEL_QUERIES = ("Cache", "GetSkelQuery", "ComputeSkelBindings", "GetSkinningQuery", "BakeSkinning")
READER = PACKAGE / "usd" / "skinning.py"


def _name(path: Path) -> str:
    return path.relative_to(PACKAGE.parent).as_posix()


def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(), filename=str(path))


def _imports(tree: ast.Module):
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom) and node.module:
            yield node.lineno, node.module


def test_the_package_has_modules():
    assert len(MODULES) > 40
    assert READER.is_file()


@pytest.mark.parametrize("path", MODULES, ids=_name)
def test_module_size(path):
    lines = len(path.read_text().splitlines())
    assert lines <= MAX_MODULE_LINES, f"{_name(path)}: {lines} lines (at most {MAX_MODULE_LINES})"


def test_function_size():
    long = []
    for path in MODULES:
        for node in ast.walk(_tree(path)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                if length > MAX_FUNCTION_LINES:
                    long.append(f"{_name(path)}:{node.lineno} {node.name} ({length} lines)")
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines: {long}"


def test_array_packages_and_commands_do_not_import_pxr():
    found = []
    for package in NO_PXR_PACKAGES:
        for path in sorted((PACKAGE / package).rglob("*.py")):
            for line, module in _imports(_tree(path)):
                if module == "pxr" or module.startswith("pxr."):
                    found.append(f"{_name(path)}:{line}")
    assert not found, f"pxr imported in an array package or a command: {found}"


def test_only_the_commands_import_the_commands():
    found = []
    for path in MODULES:
        if path.parent.name == "commands" or path.name in ("cli.py", "__main__.py"):
            continue
        for line, module in _imports(_tree(path)):
            if module.startswith("charanim_usd.commands") or module.startswith("charanim_usd.cli"):
                found.append(f"{_name(path)}:{line} imports {module}")
    assert not found, f"the library imports its CLI: {found}"


def test_one_module_runs_usdskel_queries():
    found = []
    for path in MODULES:
        if path == READER:
            continue
        for node in ast.walk(_tree(path)):
            if isinstance(node, ast.Attribute) and node.attr in SKEL_QUERIES:
                base = node.value
                # UsdSkel.Cache / UsdSkel.BakeSkinning, or cache.GetSkelQuery(...) and friends
                if node.attr in ("Cache", "BakeSkinning") and not (
                    isinstance(base, ast.Name) and base.id == "UsdSkel"
                ):
                    continue
                found.append(f"{_name(path)}:{node.lineno} {node.attr}")
    assert not found, f"UsdSkel queries outside {_name(READER)}: {found}"


def test_schema_names_come_from_the_tokens():
    from charanim_usd.schemas import tokens as schema_tokens

    names = set(schema_tokens.PROPERTY_NAMES) | set(schema_tokens.SCHEMA_TYPES)
    tokens = PACKAGE / "schemas" / "tokens.py"
    found = []
    for path in MODULES:
        if path == tokens or path.parent.name == "schemas" and path.name == "generate.py":
            continue
        tree = _tree(path)
        docstrings = {
            id(node.body[0].value)
            for node in ast.walk(tree)
            if isinstance(node, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef))
            and node.body
            and isinstance(node.body[0], ast.Expr)
            and isinstance(node.body[0].value, ast.Constant)
        }
        for node in ast.walk(tree):
            is_text = isinstance(node, ast.Constant) and isinstance(node.value, str)
            if is_text and id(node) not in docstrings and node.value in names:
                found.append(f"{_name(path)}:{node.lineno} {node.value!r}")
    assert not found, f"schema names spelled out instead of schemas.tokens: {found}"


def _package_graph() -> dict:
    """Which of the package's folders (and top-level modules) each one imports."""
    graph: dict = {}
    for path in MODULES:
        parts = path.relative_to(PACKAGE).parts
        if len(parts) == 1:
            continue  # the package's __init__, cli, errors, progress: the entry points and the base
        src = parts[0]
        for _, module in _imports(_tree(path)):
            if module.startswith("charanim_usd."):
                dst = module.split(".")[1]
                if dst != src and (PACKAGE / dst).is_dir():
                    graph.setdefault(src, set()).add(dst)
    return graph


def test_the_folders_import_each_other_without_cycles():
    """The layers stack: no folder imports one that imports it back (directly or round a loop)."""
    graph = _package_graph()
    assert graph["layers"] >= {"fit", "texture", "anim", "usd"}  # the graph is really read
    cycles = []

    def visit(node, trail):
        for nxt in sorted(graph.get(node, ())):
            if nxt in trail:
                cycles.append(" -> ".join([*trail[trail.index(nxt) :], nxt]))
            else:
                visit(nxt, [*trail, nxt])

    for start in sorted(graph):
        visit(start, [start])
    assert not cycles, f"import cycles between folders: {sorted(set(cycles))}"
