"""Text from outside the station (the robot's status, a mission file) made safe to show.

viser renders HTML widgets and Markdown as markup in every browser, so a robot-supplied string
such as ``<img src=x onerror=...>`` would run as script there. Everything the robot says goes
through one of these before it is put into HTML or Markdown.
"""

from __future__ import annotations

import html
import re

# CommonMark lets any ASCII punctuation be escaped with a backslash; these could start markup
# (emphasis, code, links, images, tables, headings, lists, strikethrough) anywhere in a line.
_MARKDOWN_SPECIAL = re.compile(r"([\\`*_{}\[\]()#+\-.!|~])")
MAX_SHOWN = 500  # characters of one robot string shown (the agent clips echoes too)


def _one_line(value: object) -> str:
    text = " ".join(str(value).split())  # newlines would end a table row or start a block
    return text if len(text) <= MAX_SHOWN else text[:MAX_SHOWN] + "…"


def html_text(value: object) -> str:
    """As text inside HTML (element content or a quoted attribute)."""
    return html.escape(_one_line(value), quote=True)


def md_text(value: object) -> str:
    """As text inside Markdown (a table cell included): markup characters escaped, then HTML."""
    return html.escape(_MARKDOWN_SPECIAL.sub(r"\\\1", _one_line(value)), quote=False)
