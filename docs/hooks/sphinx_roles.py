"""MkDocs hook: the Sphinx cross-reference roles of the docstrings (``:class:`~a.b.C```,
``:meth:``, ``:func:``, ...) as plain code in the rendered API pages.

mkdocstrings renders a role's target as inline code but keeps the role name in front
(``:class:<code>~dspgd.x.C</code>``). This hook drops the role name and, for a ``~`` target,
keeps the last dotted name, as Sphinx shows it (``C``)."""

from __future__ import annotations

import re

ROLE = re.compile(
    r":(?:class|meth|func|mod|attr|data|exc|obj|const|ref|py:\w+):<code>(~?)([^<]*)</code>"
)


def _plain(match: re.Match) -> str:
    tilde, target = match.groups()
    return f"<code>{target.rsplit('.', 1)[-1] if tilde else target}</code>"


def on_post_page(output: str, **kwargs) -> str:
    """Rewrite the roles of one rendered page (MkDocs ``on_post_page`` event)."""
    return ROLE.sub(_plain, output)
