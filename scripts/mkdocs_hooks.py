"""MkDocs hooks for the manual (mkdocs.yml, ``hooks``): the API reference's docstrings are
written for Python's ``help()`` and editors, with Sphinx-style roles such as
``:func:`robokin.fk```; mkdocstrings renders their Markdown but not the roles, which would
show as ``:func:robokin.fk``.  :func:`resolve_roles` turns each into its code, linked to the
object's entry where the page documents it."""

from __future__ import annotations

import html
import re
from typing import Any

# a role as Markdown leaves it: the role's name, then the code span of its target
ROLE = re.compile(r":(?:func|class|meth|mod|data|attr|exc|obj|const):<code>([^<]*)</code>")
ANCHOR = re.compile(r'\bid="([^"]+)"')


def resolve_roles(text: str) -> str:
    """``text`` (a page's HTML) with every role shown as its target's code: ``~a.b.c`` as
    ``c``, and a link to the entry where an element of the page has the target's id (the
    full name, as mkdocstrings gives its headings; ``Table`` is ``robokin.Table``)."""
    ids = set(ANCHOR.findall(text))

    def code(match: re.Match[str]) -> str:
        target = html.unescape(match.group(1)).strip()
        shown = target.lstrip("~")
        name = shown.removesuffix("()")
        if target.startswith("~"):
            shown = shown.rsplit(".", 1)[-1]
        span = f"<code>{html.escape(shown)}</code>"
        for anchor in (name, f"robokin.{name}"):  # a name relative to the package, too
            if anchor in ids:
                return f'<a href="#{html.escape(anchor)}">{span}</a>'
        return span

    return ROLE.sub(code, text)


def on_page_content(html_text: str, **_: Any) -> str:
    """MkDocs' hook: each page's HTML after its Markdown is rendered."""
    return resolve_roles(html_text)
