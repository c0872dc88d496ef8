"""Text from outside (file names, a model file's strings) shown as the characters it is, in Markdown or a toast."""
from __future__ import annotations

import html
import re

SHOWN_CHARS = 120  # a name longer than this is cut: it is a label, not a document
# everything Markdown or HTML could read as markup: links and images, emphasis, code, tags, entities
_MARKUP = re.compile(r"([\\`*_{}\[\]()<>#!|~&:])")


def plain(text) -> str:
    """`text` cut to SHOWN_CHARS with every markup character backslash-escaped (and no line breaks),
    so '![x](http://host/)' shows as those characters and never makes the browser fetch anything."""
    text = " ".join(str(text).split())
    if len(text) > SHOWN_CHARS:
        text = text[:SHOWN_CHARS - 1] + "…"
    return _MARKUP.sub(r"\\\1", text)


def in_error(text) -> str:
    """`text` for a gr.Error message: cut, and HTML-escaped (the toast renders sanitized HTML, where an
    <img> from a model file or a file name would still make the browser fetch its address)."""
    text = str(text)
    if len(text) > 4 * SHOWN_CHARS:
        text = text[:4 * SHOWN_CHARS - 1] + "…"
    return html.escape(text, quote=False)


_SERVER_PATH = re.compile(r"(?:[A-Za-z]:)?(?:[/\\][\w.+@-]+){2,}")


def failure(err: BaseException) -> str:
    """'Type: message' of an exception for a user, the server's paths cut to their last part (a full disk
    names the session folder; tracebacks of libraries name the install)."""
    text = _SERVER_PATH.sub(lambda m: re.split(r"[/\\]", m.group(0))[-1], str(err))
    return in_error(f"{type(err).__name__}: {text}")


def separated(value) -> str:
    """A number as a table shows it: thousands separated ('1,061,452.49', '1,000'); anything else as it is, and
    nothing for a missing one."""
    if value is None or (isinstance(value, float) and value != value):
        return ""
    if isinstance(value, bool) or not isinstance(value, (int, float)) and not hasattr(value, "dtype"):
        return str(value)
    return f"{value.item() if hasattr(value, 'item') else value:,}"
