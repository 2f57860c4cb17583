"""The package's shape, read from its source with ``ast`` (imports inside functions included,
imports under ``if TYPE_CHECKING:`` left out: they are never executed):
no import cycle between files, no library module importing the command line, no import of the
package's own modules inside a function. The layers themselves are import-linter's contract
(``[tool.importlinter]`` in pyproject.toml), checked by ``lint-imports`` in scripts/test.sh."""

from __future__ import annotations

import ast
import pathlib

PKG = pathlib.Path(__file__).resolve().parents[2] / "twsbr_jax"


def _modules() -> dict[str, pathlib.Path]:
    out = {}
    for p in PKG.rglob("*.py"):
        parts = list(p.relative_to(PKG.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _imports(mod: str, path: pathlib.Path, known: set[str]):
    """``(target module, inside a function)`` of each import of the package's own modules."""
    is_pkg = path.name == "__init__.py"
    tree = ast.parse(path.read_text())
    typing_only = {id(n) for block in ast.walk(tree)
                   if isinstance(block, ast.If) and "TYPE_CHECKING" in ast.unparse(block.test)
                   for n in ast.walk(block)}  # annotations' imports: never executed
    for node in ast.walk(tree):
        if not isinstance(node, (ast.Import, ast.ImportFrom)) or id(node) in typing_only:
            continue
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            base = mod.split(".") if is_pkg else mod.split(".")[:-1]
            if node.level:
                base = base[: len(base) - (node.level - 1)]
                prefix = ".".join(base + ([node.module] if node.module else []))
            else:
                prefix = node.module or ""
            subs = [f"{prefix}.{a.name}" for a in node.names if f"{prefix}.{a.name}" in known]
            names = subs + ([prefix] if len(subs) < len(node.names) else [])
        for name in names:
            parts = name.split(".")
            for i in range(len(parts), 0, -1):
                cand = ".".join(parts[:i])
                if cand in known and cand != mod:
                    yield cand, node.col_offset > 0
                    break


def _graph():
    mods = _modules()
    edges, local = {m: set() for m in mods}, []
    for m, p in mods.items():
        for target, inside in _imports(m, p, set(mods)):
            edges[m].add(target)
            if inside:
                local.append(f"{m} -> {target}")
    return edges, local


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, comps = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(edges[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return comps


def test_no_import_cycle_between_files():
    edges, _ = _graph()
    assert _cycles(edges) == []


def test_the_cycle_finder_finds_a_cycle():
    """The check above can fail: a two-module knot is found."""
    assert _cycles({"a": {"b"}, "b": {"a", "c"}, "c": set()}) == [["a", "b"]]


#: Entry points: ``python -m twsbr_jax`` runs the command line; no module imports them.
ENTRY_POINTS = {"twsbr_jax.__main__", "twsbr_jax.cli.__main__"}


def test_no_library_module_imports_the_command_line():
    edges, _ = _graph()
    cli = "twsbr_jax.cli"
    bad = [f"{a} -> {b}" for a, targets in edges.items() for b in targets
           if (b == cli or b.startswith(cli + ".")) and not (a == cli or a.startswith(cli + "."))
           and a not in ENTRY_POINTS]
    assert bad == []


def test_no_module_imports_an_entry_point():
    """``python -m twsbr_jax`` is the command line's entry point, not a library module."""
    edges, _ = _graph()
    assert "twsbr_jax.__main__" in edges
    assert [f"{a} -> {b}" for a, targets in edges.items() for b in targets if b in ENTRY_POINTS] == []


def test_no_import_of_the_package_inside_a_function():
    """Imports inside functions are for optional dependencies only (Dask, python-control, ...)."""
    _, local = _graph()
    assert local == []


def test_the_library_reads_no_fault_hook():
    """Fault injection lives in tests/ (a plugin the tests load into their subprocesses)."""
    hits = [str(p.relative_to(PKG.parent)) for p in PKG.rglob("*.py") if "TWSBR_FAULT" in p.read_text()]
    assert hits == []
