"""The layering of docs/architecture.md, read from the source with ``ast`` (nothing imported,
nothing compiled): the import graph of ``gem_mjx/``, ``envs/`` and ``viz/`` (imports inside
functions count), its layers without a cycle, ``viz`` free of ``gem_mjx``, the doc's tables
matching the graph, a docstring on every module and no function over 60 lines."""

from __future__ import annotations

import ast
import functools
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("gem_mjx", "envs", "viz")
DOC = ROOT / "docs" / "architecture.md"
MAX_FUNCTION_LINES = 60


@functools.cache
def modules() -> dict[str, Path]:
    """``{dotted module name: file}`` of every module of the packages (a package is its ``__init__``)."""
    out = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


@functools.cache
def tree(module: str) -> ast.Module:
    return ast.parse(modules()[module].read_text(), filename=str(modules()[module]))


def where(module: str, node: ast.AST | None = None) -> str:
    return f"{modules()[module].relative_to(ROOT)}:{getattr(node, 'lineno', 1)}"


def _known(name: str) -> str | None:
    """The project module ``name`` is, or is in (``a.b.attr`` -> ``a.b``); None if not ours."""
    while name and name not in modules():
        name = name.rpartition(".")[0]
    return name or None


def _targets(module: str, node: ast.AST) -> list[str]:
    """The project modules an import statement of ``module`` imports."""
    if isinstance(node, ast.Import):
        names = [alias.name for alias in node.names]
    elif isinstance(node, ast.ImportFrom):
        base = node.module or ""
        if node.level:  # relative: from the module's package upwards
            parts = module.split(".")
            package = parts[:len(parts) - node.level + (modules()[module].name == "__init__.py")]
            base = ".".join(package + ([base] if base else []))
        # ``from a import b``: the submodule a.b if there is one, else a
        names = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules() else base for alias in node.names]
    else:
        return []
    return [t for t in map(_known, names) if t is not None and t != module]


def imports(module: str) -> dict[str, ast.AST]:
    """``{project module: its first import statement}`` of ``module``, at any depth."""
    found: dict[str, ast.AST] = {}
    for node in sorted(ast.walk(tree(module)), key=lambda n: getattr(n, "lineno", 0)):
        for target in _targets(module, node):
            found.setdefault(target, node)
    return found


def module_level_imports(module: str) -> set[str]:
    """What ``module`` imports when it is imported: not inside a function."""
    found, todo = set(), list(tree(module).body)
    while todo:
        node = todo.pop()
        if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            found.update(_targets(module, node))
            todo.extend(ast.iter_child_nodes(node))
    return found


def graph() -> dict[str, set[str]]:
    return {m: set(imports(m)) for m in modules()}


def layer(module: str) -> str:
    """The layer of docs/architecture.md a module belongs to."""
    for prefix in ("gem_mjx.host", "gem_mjx.cli"):
        if module == prefix or module.startswith(prefix + "."):
            return prefix
    return module.split(".")[0]


def layer_edges() -> dict[tuple[str, str], tuple[str, str]]:
    """``{(layer, imported layer): (an importing module, the module it imports)}``."""
    edges = {}
    for module, targets in sorted(graph().items()):
        for target in sorted(targets):
            if layer(module) != layer(target):
                edges.setdefault((layer(module), layer(target)), (module, target))
    return edges


def find_cycle(nodes, successors) -> list | None:
    """One cycle of the directed graph, as its nodes in order, or None."""
    state: dict = {}
    stack: list = []

    def visit(node):
        state[node] = "open"
        stack.append(node)
        for nxt in sorted(successors(node)):
            if state.get(nxt) == "open":
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        state[node] = "done"
        stack.pop()
        return None

    for node in sorted(nodes):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_the_layers_import_each_other_without_a_cycle():
    edges = layer_edges()
    layers = {layer(m) for m in modules()}
    cycle = find_cycle(layers, lambda a: {b for (x, b) in edges if x == a})
    assert cycle is None, "import cycle between layers " + " -> ".join(cycle) + ": " + "; ".join(
        f"{edges[a, b][0]} ({where(edges[a, b][0], imports(edges[a, b][0])[edges[a, b][1]])}) imports {edges[a, b][1]}"
        for a, b in zip(cycle, cycle[1:]))


def test_viz_imports_nothing_from_gem_mjx():
    bad = [f"{where(m, node)}: {m} imports {target}" for m in modules() if layer(m) == "viz"
           for target, node in imports(m).items() if layer(target) != "viz"]
    assert not bad, "viz/ gets plain data from the host and imports only itself:\n" + "\n".join(bad)


def test_the_algorithm_and_envs_import_no_layer_above_them():
    above = {"gem_mjx": {"gem_mjx.host", "gem_mjx.cli", "viz"}, "envs": {"gem_mjx", "gem_mjx.host", "gem_mjx.cli", "viz"}}
    bad = [f"{where(m, node)}: {m} imports {target}" for m in modules() if layer(m) in above
           for target, node in imports(m).items() if layer(target) in above[layer(m)]]
    assert not bad, "\n".join(bad)


def test_no_module_level_import_cycle():
    # Imports that run when the module is imported (not inside a function): a cycle among them
    # fails or half-initializes a module depending on which is imported first.
    cycle = find_cycle(modules(), module_level_imports)
    assert cycle is None, "module-level import cycle: " + " -> ".join(f"{m} ({where(m)})" for m in cycle)


def test_every_module_has_a_docstring():
    missing = [where(m) + f" {m}" for m in modules() if not ast.get_docstring(tree(m))]
    assert not missing, "modules without a docstring:\n" + "\n".join(missing)


def test_no_function_is_over_60_lines():
    long = []
    for module in modules():
        for node in ast.walk(tree(module)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1  # from the def, decorators excluded
                if lines > MAX_FUNCTION_LINES:
                    long.append(f"{where(module, node)} {module}.{node.name}: {lines} lines")
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines (split them into named helpers):\n" + "\n".join(long)


# ---------------------------------------------------------------- docs/architecture.md


def doc_tables(header: list[str]) -> list[list[list[str]]]:
    """The rows (cells stripped of backticks) of every table of the doc with ``header``."""
    tables, rows, in_table = [], None, False
    for line in DOC.read_text().splitlines() + [""]:
        if not line.startswith("|"):
            if rows is not None:
                tables.append(rows)
            rows, in_table = None, False
            continue
        cells = [c.strip().replace("`", "") for c in line.strip().strip("|").split("|")]
        if not in_table:
            in_table, rows = True, [] if cells == header else None
        elif rows is not None and not set("".join(cells)) <= set("-: "):  # not the |---| line
            rows.append(cells)
    return tables


def doc_module(path: str) -> str:
    """``gem_mjx/host/run_dir.py`` -> ``gem_mjx.host.run_dir`` (``__init__.py``: the package)."""
    parts = Path(path).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def doc_import(name: str, module: str) -> str | None:
    """A name of the imports column: relative to the row's top package, else absolute."""
    top = module.split(".")[0]
    for candidate in (f"{top}.{name}", name):
        if candidate in modules():
            return candidate
    return None


def test_the_doc_lists_every_module_with_what_it_imports():
    rows = [row for table in doc_tables(["module", "imports", "owns"]) for row in table]
    assert rows, f"{DOC.relative_to(ROOT)} has no | module | imports | owns | table"
    documented = {doc_module(row[0]): row for row in rows}
    problems = [f"docs/architecture.md lists {row[0]} twice" for row in rows
                if [r[0] for r in rows].count(row[0]) > 1]
    problems += [f"docs/architecture.md lists {row[0]}, which does not exist" for m, row in documented.items()
                 if m not in modules()]
    problems += [f"{where(m)} {m} is not in a | module | imports | owns | table of docs/architecture.md"
                 for m in modules() if m not in documented]
    for module, row in documented.items():
        if module not in modules():
            continue
        names = [n.strip() for n in row[1].split(",") if n.strip() not in ("", "-", "—")]
        listed = {doc_import(n, module) or f"?{n}" for n in names}
        found = imports(module)
        problems += [f"docs/architecture.md: {row[0]} imports {n[1:]}, which is not a module" for n in listed
                     if n.startswith("?")]
        problems += [f"{where(module, found[t])} {module} imports {t}, missing from its row in docs/architecture.md"
                     for t in sorted(set(found) - listed)]
        problems += [f"docs/architecture.md: {row[0]} is said to import {t}, which {where(module)} does not"
                     for t in sorted(listed - set(found)) if not t.startswith("?")]
    assert not problems, "\n".join(problems)


def test_the_doc_lists_what_each_layer_imports():
    (table,) = doc_tables(["layer", "imports"])
    documented = {(row[0], n.strip()) for row in table for n in row[1].split(",") if n.strip() not in ("", "-", "—")}
    edges = layer_edges()
    problems = [f"{where(m, imports(m)[t])}: {m} imports {t}, so {a} imports {b}: not in docs/architecture.md's layer table"
                for (a, b), (m, t) in edges.items() if (a, b) not in documented]
    problems += [f"docs/architecture.md's layer table says {a} imports {b}; no module of {a} does"
                 for a, b in sorted(documented - set(edges))]
    problems += [f"docs/architecture.md's layer table lacks the layer {x}" for x in sorted({layer(m) for m in modules()})
                 if x not in {row[0] for row in table}]
    assert not problems, "\n".join(problems)


def test_the_checks_read_small_cases_right():
    assert find_cycle("abc", {"a": "b", "b": "c", "c": "a"}.get) == ["a", "b", "c", "a"]
    assert find_cycle("abc", {"a": "bc", "b": "c", "c": ""}.get) is None
    assert doc_module("gem_mjx/host/__init__.py") == "gem_mjx.host" and doc_module("envs/base.py") == "envs.base"
    assert doc_import("host.run_dir", "gem_mjx.cli") == "gem_mjx.host.run_dir"
    assert doc_import("envs", "gem_mjx.train") == "envs" and doc_import("nope", "viz") is None
    assert re.fullmatch(r"gem_mjx/\S+:\d+", where("gem_mjx.config", tree("gem_mjx.config").body[0]))
