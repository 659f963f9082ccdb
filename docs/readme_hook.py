"""MkDocs hook (mkdocs.yml ``hooks``): the site's pages that are files outside ``docs/``.

``index.md`` is the repository's README and ``changelog.md`` its CHANGELOG, generated at
build time so that each stays one file; the README's paths into ``docs/`` become paths from
the site's root, and its ``docs/NAME.md`` references become links.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path
from typing import Any

from mkdocs.structure.files import File, Files

ROOT = Path(__file__).resolve().parents[1]

#: the generated pages: site path -> repository file
PAGES = {"index.md": "README.md", "changelog.md": "CHANGELOG.md"}


def _readme(text: str) -> str:
    text = re.sub(r"\]\(docs/", "](", text)  # images and links into docs/
    # `docs/network.md` (a page or file of the site) as a link to it
    return re.sub(r"`docs/([a-z0-9.-]+\.(?:md|json))`", r"[\1](\1)", text)


def on_files(files: Files, config: Any) -> Files:
    for uri, source in PAGES.items():
        text = (ROOT / source).read_text(encoding="utf-8")
        files.append(File.generated(config, uri, content=_readme(text)))
    return files


#: a Sphinx role in a rendered docstring, ``:class:`~formflight.x.Y``` -> ``Y``
_ROLE = re.compile(r":(?:class|func|data|mod|meth|attr|exc|obj):<code>(~?)([\w.]+)</code>")
#: the anchor of a documented object on a page
_ANCHOR = re.compile(r'id="(formflight(?:\.\w+)*)"')


def _top_level() -> set[str]:
    """The names ``formflight/__init__.py`` exports (documented on the API's first page)."""
    tree = ast.parse((ROOT / "formflight" / "__init__.py").read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets
        ):
            return set(ast.literal_eval(node.value))
    return set()


def _suffixes(anchors: list[str]) -> dict[str, str]:
    """Every dotted tail of the page's objects (``Scenario``, ``model.Scenario``, ...) that
    names one object only, to its full path."""
    seen: dict[str, set[str]] = {}
    for full in anchors:
        parts = full.split(".")
        for k in range(1, len(parts) + 1):
            seen.setdefault(".".join(parts[-k:]), set()).add(full)
    return {tail: next(iter(fulls)) for tail, fulls in seen.items() if len(fulls) == 1}


def on_page_content(html: str, page: Any, config: Any, files: Files) -> str:
    """The docstrings' Sphinx roles (``:class:`X```) as code, linked to the object they
    name: a full path, an object on the same page by its tail, or a top-level export."""
    local = _suffixes(_ANCHOR.findall(html))
    exported = _top_level()

    def link(match: re.Match[str]) -> str:
        short, name = match.groups()
        title = name.rsplit(".", 1)[-1] if short else name
        target = local.get(name) or (f"formflight.{name}" if name in exported else name)
        # autorefs resolves it, or leaves the code unlinked (optional: no warning)
        return f'<autoref identifier="{target}" optional><code>{title}</code></autoref>'

    return _ROLE.sub(link, html)
