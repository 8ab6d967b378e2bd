"""MkDocs hook: render the Sphinx roles of the docstrings (``:class:`X```) as plain code.

mkdocstrings' numpy parser keeps the role name in front of the rendered code span
(``:meth:<code>solve</code>``); the API pages show just the code span.
"""

import re

_ROLE = re.compile(r":(?:py:)?(?:class|meth|func|attr|data|mod|exc|obj):<code>~?([^<]*)</code>")


def _short(match: re.Match) -> str:
    # ``~pkg.mod.Name`` displays as ``Name`` in Sphinx; keep that reading
    text = match.group(1)
    return f"<code>{text.rsplit('.', 1)[-1] if match.group(0).count('~') else text}</code>"


def on_page_content(html: str, **kwargs) -> str:
    """Strip the role names in front of code spans."""
    return _ROLE.sub(_short, html)
