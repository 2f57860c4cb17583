"""Where a module's tests are: every package module has a test file of its own name
(``tests/<layer>/test_<module>.py``) or is named on the ``Covers:`` line of a test file's
docstring, so that ``grep -rl twsbr_jax.sim.slots tests/`` lists its tests (docs/architecture.md,
"Finding a module's tests"). A ``Covers:`` line names the package modules whose behaviour the
file's tests call, directly or through a public function whose work is in that module, by their
full dotted names (continuation lines indented); it names only modules that exist.
"""

from __future__ import annotations

import ast
import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[2]
PKG, TESTS = ROOT / "twsbr_jax", ROOT / "tests"
# the tests of the package as a whole (layers, docs, benchmarks against the paper), whose files
# need no Covers line
WHOLE = {"tests/package/test_architecture.py", "tests/package/test_docs_text.py",
         "tests/package/test_test_layout.py", "tests/benchmarks/test_baselines.py"}


def package_modules() -> dict[str, pathlib.Path]:
    """``{dotted name: path}`` of the package's modules, packages' ``__init__`` and ``__main__``
    left out (entry points and re-exports, tested through the modules they name)."""
    out = {}
    for p in sorted(PKG.rglob("*.py")):
        if p.name not in ("__init__.py", "__main__.py"):
            out[".".join(p.relative_to(ROOT).with_suffix("").parts)] = p
    return out


def all_test_files() -> list[pathlib.Path]:
    return sorted(p for p in TESTS.rglob("test_*.py") if "faults" not in p.parts)


def covers(path: pathlib.Path) -> list[str] | None:
    """The modules of the ``Covers:`` line of ``path``'s docstring (None where it has none)."""
    doc = ast.get_docstring(ast.parse(path.read_text())) or ""
    m = re.search(r"^Covers:(.*(?:\n[ \t]+.*)*)", doc, re.M)
    return None if m is None else [n.strip() for n in m.group(1).split(",") if n.strip()]


def own_test_file(module: str) -> pathlib.Path:
    """``tests/<layer>/test_<module>.py`` of ``twsbr_jax.<layer>[.<sub>].<module>``."""
    parts = module.split(".")
    return TESTS / parts[1] / f"test_{parts[-1]}.py"


def test_every_module_has_tests_that_name_it():
    named = {m for p in all_test_files() for m in covers(p) or ()}
    missing = [m for m in package_modules() if m not in named and not own_test_file(m).exists()]
    assert not missing, f"modules with no test file of their name and on no Covers line: {missing}"


def test_covers_lines_name_existing_modules():
    mods = package_modules()
    bad = {str(p.relative_to(ROOT)): [m for m in covers(p) or () if m not in mods] for p in all_test_files()}
    bad = {f: ms for f, ms in bad.items() if ms}
    assert not bad, f"Covers lines naming no package module: {bad}"


def test_every_test_file_says_what_it_covers():
    without = [str(p.relative_to(ROOT)) for p in all_test_files()
               if str(p.relative_to(ROOT)) not in WHOLE and not covers(p)]
    assert not without, f"test files with no Covers line in their docstring: {without}"


def test_a_grep_for_a_module_finds_its_tests():
    """``grep -rl twsbr_jax.sim.slots tests/``: the full dotted name is on a line of the file."""
    for p in all_test_files():
        text = p.read_text()
        for m in covers(p) or ():
            assert re.search(rf"\b{re.escape(m)}\b", text), (p, m)


def test_test_file_names_are_unique():
    """Two test files of one name in different folders collide in pytest's rootdir import mode
    (the tests' folders are not packages): ``tests/analysis/test_report.py`` beside
    ``tests/tuning/test_report.py`` fails collection."""
    seen: dict[str, list[str]] = {}
    for p in TESTS.rglob("test_*.py"):
        seen.setdefault(p.name, []).append(str(p.relative_to(ROOT)))
    twice = {name: paths for name, paths in seen.items() if len(paths) > 1}
    assert not twice, f"test files of one name: {twice}"
