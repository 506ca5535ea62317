"""Sections and code blocks of the README (Markdown) and of the Sphinx pages in docs/ (reST), for the
tests that run what the documentation shows."""

from __future__ import annotations

import re
import textwrap
from pathlib import Path

_UNDERLINE = re.compile(r"([=\-~^\"'`#*+])\1+")


def _headings(lines: list[str], markdown: bool) -> list[tuple[int, str, int]]:
    """(line index, title, level) of every heading, code blocks skipped; rST levels in order of first use."""
    found: list[tuple[int, str, int]] = []
    chars: list[str] = []
    fence = False
    for i, line in enumerate(lines):
        if markdown:
            if line.lstrip().startswith("```"):
                fence = not fence
            m = re.match(r"(#+) (.*)", line)
            if m and not fence:
                found.append((i, m.group(2).strip(), len(m.group(1))))
        elif (
            i + 1 < len(lines)
            and line.strip()
            and not line.startswith(" ")
            and _UNDERLINE.fullmatch(lines[i + 1])
            and len(lines[i + 1]) >= len(line.rstrip())
        ):
            ch = lines[i + 1][0]
            if ch not in chars:
                chars.append(ch)
            found.append((i, line.strip(), chars.index(ch)))
    return found


def section(path: Path, heading: str | None = None) -> str:
    """The text of ``path`` under ``heading`` up to the next heading of the same or a higher level (the whole
    file when ``heading`` is None)."""
    text = path.read_text(encoding="utf-8")
    if heading is None:
        return text
    lines = text.split("\n")
    heads = _headings(lines, path.suffix == ".md")
    for k, (i, title, level) in enumerate(heads):
        if title == heading:
            end = next((j for j, _, lv in heads[k + 1 :] if lv <= level), len(lines))
            return "\n".join(lines[i:end])
    raise AssertionError(f"{path.name}: no section {heading!r}")


def _blocks(text: str, lang: str) -> list[tuple[int, str]]:
    """(line index, body) of each ``lang`` code block of ``text``: Markdown fences (```lang) or rST
    ``.. code-block:: lang`` directives (options skipped, the body dedented), in order."""
    lines = text.split("\n")
    found: list[tuple[int, str]] = []
    i = 0
    while i < len(lines):
        fence = re.fullmatch(rf"(\s*)```{lang}\s*", lines[i])
        directive = re.fullmatch(rf"(\s*)\.\. code-block:: {lang}\s*", lines[i])
        body: list[str] = []
        if fence:
            j = i + 1
            while not lines[j].strip().startswith("```"):
                body.append(lines[j])
                j += 1
        elif directive:
            indent = len(directive.group(1))
            j = i + 1
            while j < len(lines) and re.match(r"\s+:\w[\w-]*:", lines[j]):
                j += 1  # options
            while j < len(lines) and not (lines[j].strip() and len(lines[j]) - len(lines[j].lstrip()) <= indent):
                body.append(lines[j])
                j += 1
        else:
            i += 1
            continue
        found.append((i, textwrap.dedent("\n".join(body)).strip("\n") + "\n"))
        i = j + 1
    return found


def code_blocks(text: str, lang: str) -> list[str]:
    """The ``lang`` code blocks of ``text`` (Markdown or reStructuredText), in order."""
    return [body for _, body in _blocks(text, lang)]


def blocks_by_section(path: Path, lang: str) -> list[tuple[str | None, int, str]]:
    """(the nearest heading above it, its index in the page, the block) for every ``lang`` block of ``path``."""
    lines = path.read_text(encoding="utf-8").split("\n")
    heads = _headings(lines, path.suffix == ".md")
    out = []
    for n, (at, block) in enumerate(_blocks("\n".join(lines), lang)):
        title = max(((i, t) for i, t, _ in heads if i < at), default=(0, None))[1]
        out.append((title, n, block))
    return out
