"""MkDocs hook (mkdocs.yml ``hooks``): the site's pages that are files outside ``docs/``.

``index.md`` is the repository's README and ``changelog.md`` its CHANGELOG, generated at
build time so that each stays one file; the README's paths into ``docs/`` become paths from
the site's root, and its ``docs/NAME.md`` references become links.
"""

from __future__ import annotations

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


def _link(match: re.Match[str]) -> str:
    short, name = match.groups()
    title = name.rsplit(".", 1)[-1] if short else name
    # a cross-reference where the name resolves (full dotted names), plain code elsewhere
    return f'<autoref identifier="{name}" optional><code>{title}</code></autoref>'


def on_page_content(html: str, page: Any, config: Any, files: Files) -> str:
    """The docstrings' Sphinx roles (``:class:`X```) as code, linked where ``X`` resolves."""
    return _ROLE.sub(_link, html)
