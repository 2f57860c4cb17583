r"""Build helpers of the documentation site (mkdocs.yml): nothing here is part of the package.

- The pages in ``docs/`` show figures of ``results/`` by relative links (``../results/x.png``), so
  that they render on GitHub as they are. MkDocs only publishes files under ``docs/``: the hook
  ``on_files`` adds each figure that a page links to, under the same path relative to the site
  root, and ``on_page_markdown`` points the link there.
- GitHub needs a ``|`` in a table cell escaped even inside a code span (`` `a\|b` ``); Python-
  Markdown would show that backslash, so ``on_page_markdown`` drops it there.
- The package's docstrings use Sphinx roles (``:func:`twsbr_jax.plan_sweep```), which Markdown
  does not know. The griffe extension :class:`SphinxRoles` (loaded by mkdocstrings) turns each
  into a code span, linked to the API reference where it names one of the package root's public
  names (the only ones the reference documents), so the links survive module moves. The
  package documents a field or constant by a comment beside it (``R: float = 0.1  # [m]``) or a
  ``#:`` comment above it; the extension makes that comment its docstring.
"""

from __future__ import annotations

import io
import pathlib
import re
import tokenize

import griffe
from mkdocs.structure.files import File

#: a relative link from a page of docs/ to a figure of results/
_FIGURE = re.compile(r"\]\(\.\./(results/[^)\s]+\.(?:png|svg|jpg))\)")


def _figures(docs_dir: pathlib.Path) -> set[str]:
    return {m.group(1) for page in docs_dir.rglob("*.md") for m in _FIGURE.finditer(page.read_text())}


def on_files(files, config):
    docs_dir = pathlib.Path(config["docs_dir"])
    root = docs_dir.parent
    for rel in sorted(_figures(docs_dir)):
        if not (root / rel).is_file():
            raise FileNotFoundError(f"a page links to {rel}, which is not in the repository")
        files.append(File(rel, str(root), config["site_dir"], config["use_directory_urls"]))
    return files


_CODE = re.compile(r"`[^`\n]*`")


def _table_row(line: str) -> str:
    if not line.startswith("|"):
        return line
    return _CODE.sub(lambda m: m.group(0).replace("\\|", "|"), line)


def on_page_markdown(markdown, page, config, files):
    depth = page.file.src_uri.count("/")  # the page's folder below docs/
    markdown = _FIGURE.sub(lambda m: "](" + "../" * depth + m.group(1) + ")", markdown)
    return "\n".join(_table_row(line) for line in markdown.split("\n"))


def _comment(attr) -> str | None:
    """The ``#:`` lines above ``attr``'s assignment, else the comment that ends it."""
    try:
        lines = attr.lines_collection[attr.filepath]
    except (KeyError, AttributeError, TypeError):
        return None
    above = []
    i = attr.lineno - 2
    while i >= 0 and lines[i].lstrip().startswith("#:"):
        above.insert(0, lines[i].lstrip()[2:].strip())
        i -= 1
    if above:
        return " ".join(above)
    try:
        tokens = list(tokenize.generate_tokens(io.StringIO(attr.source + "\n").readline))
    except (tokenize.TokenError, SyntaxError):
        return None
    last = attr.endlineno - attr.lineno + 1
    comments = [t.string[1:].strip() for t in tokens if t.type == tokenize.COMMENT and t.start[0] == last]
    if comments and not re.match(r"(noqa|type:|pragma)", comments[-1]):
        return comments[-1]
    return None


_ROLE = re.compile(r":(?:py:)?(class|func|data|meth|mod|attr|obj|exc|const):`([^`]+)`")


class SphinxRoles(griffe.Extension):
    """``:role:`target``` -> a code span (``~`` keeps the last name), linked when ``target``
    ends in a public name of the package root (``twsbr_jax.sweep``, ``~twsbr_jax.plan.Execution``)."""

    def on_package(self, *, pkg, **kwargs) -> None:
        if pkg.path != "twsbr_jax":
            return
        public = {name for name, m in pkg.members.items()
                  if not name.startswith("_") and not m.is_module}

        def code(match: re.Match) -> str:
            role, target = match.groups()
            short = target.startswith("~")
            target = target.lstrip("~.").removesuffix("()")
            shown = target.rsplit(".", 1)[-1] if short else target
            last = target.rsplit(".", 1)[-1]
            if role != "mod" and last in public:
                return f"[`{shown}`][twsbr_jax.{last}]"
            return f"`{shown}`"

        seen: set[int] = set()

        def walk(obj) -> None:
            if id(obj) in seen or obj.is_alias:
                return
            seen.add(id(obj))
            if obj.docstring is None and obj.is_attribute:
                text = _comment(obj)
                if text:
                    obj.docstring = griffe.Docstring(text, parent=obj)
            if obj.docstring is not None:
                obj.docstring.value = _ROLE.sub(code, obj.docstring.value)
            for member in obj.members.values():
                walk(member)

        walk(pkg)
