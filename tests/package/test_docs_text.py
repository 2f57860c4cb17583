"""The user's documents cite nothing a user cannot look up: no internal issue numbers ("(issue
22)", "issue 21's check", an anchor ``#...-issue-22``) in docs/, README.md, mkdocs.yml or the
package's docstrings, comments and messages. An outside project's tracker, cited with its name and
``#`` (SALib issues #626 and #657), is a reference a user can follow and is allowed."""

from __future__ import annotations

import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[2]
#: "issue 22", "Issues 21 and 22", "issue-22" (a heading's anchor); not "issues #626".
CITATION = re.compile(r"\bissues?[ \t\-]+\d+", re.IGNORECASE)


def _texts():
    yield from sorted((ROOT / "docs").rglob("*.md"))
    yield ROOT / "README.md"
    yield ROOT / "mkdocs.yml"
    yield from sorted((ROOT / "twsbr_jax").rglob("*.py"))


def _citations(text: str) -> list[str]:
    return [m.group(0) for m in CITATION.finditer(text)]


def test_no_internal_issue_numbers_in_the_docs_or_the_package():
    hits = []
    for p in _texts():
        for n, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1):
            hits += [f"{p.relative_to(ROOT)}:{n}: {c}" for c in _citations(line)]
    assert hits == []


def test_the_check_finds_a_citation_and_lets_an_outside_tracker_be():
    """The check above can fail, and its pattern spares what a user can follow."""
    assert _citations("## Worst cases (issue 22)") == ["issue 22"]
    assert _citations("Issue 5 moved rows; issues 21 and 22") == ["Issue 5", "issues 21"]
    assert _citations("[the table](hardware.md#the-verdicts-issue-22)") == ["issue-22"]
    assert _citations("the question of SALib issues #626 and #657; tissue 3D; reissue") == []
