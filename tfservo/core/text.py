"""Text from contributed files made safe to print (issue 17, item 7): one helper for every message.

A scenario's keys and values, a file's name, a run directory's name reach stderr, the suite's log, ``check.json``
and the reports. Printed raw, a newline followed by ``::error file=...::`` forges a CI workflow command, and an ESC
sequence repaints the terminal. :func:`escape_control` shows every control character as its Python escape
(``\\n``, ``\\x1b``, ``\\u2028``); :func:`one_line` is what a message is made of: escaped, so it is one line, and
never starting with ``::``. Backslashes are left as they are (a message quoting ``repr`` reads the same).
"""

from __future__ import annotations

import html
import re
import unicodedata

_NAMED = {"\n": "\\n", "\r": "\\r", "\t": "\\t"}
#: Unicode's bidirectional overrides and isolates (they reorder what a reader sees: "Trojan source").
_BIDI = frozenset("\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069\u200e\u200f\u061c")
#: Markdown's punctuation that can open a link or an image, emphasis, code or a table cell (backslash-escaped).
_MD_SPECIAL = re.compile(r"([\\`*\[\]|])")


def _unsafe(ch: str) -> bool:
    return unicodedata.category(ch) in ("Cc", "Zl", "Zp") or ch in _BIDI


def _escape(ch: str) -> str:
    if ch in _NAMED:
        return _NAMED[ch]
    o = ord(ch)
    return f"\\x{o:02x}" if o < 0x100 else f"\\u{o:04x}"


def escape_control(text: object) -> str:
    """``str(text)`` with each control character (C0, DEL, C1), line or paragraph separator and bidirectional
    control shown as its escape (``\\n``, ``\\x1b``, ``\\u202e``); everything else unchanged."""
    s = str(text)
    if s.isprintable() and not any(ch in _BIDI for ch in s):  # the common case, fast
        return s
    return "".join(_escape(ch) if _unsafe(ch) else ch for ch in s)


def one_line(text: object) -> str:
    """A message safe to print: :func:`escape_control` (so one line), and never starting with ``::`` (a GitHub
    Actions workflow command)."""
    s = escape_control(text)
    return " " + s if s.startswith("::") else s


def escape_markdown(text: object) -> str:
    """Text shown literally, on one line, in Markdown (a report, a recording's document): control characters
    escaped (:func:`escape_control`), HTML's ``&<>`` as entities (no raw HTML: no ``<script>``) and Markdown's
    ``\\ ` * [ ] |`` backslash-escaped (no link, image, code span or table cell of its own)."""
    return _MD_SPECIAL.sub(r"\\\1", html.escape(escape_control(text), quote=False))


def code_fence(text: str) -> str:
    """A backtick fence longer than any run of backticks in ``text`` (at least three): a fenced block of ``text``
    that ``text`` cannot close."""
    longest = max((len(m) for m in re.findall(r"`+", text)), default=0)
    return "`" * max(3, longest + 1)
