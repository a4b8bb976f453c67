"""Markdown (``report.md``, ``compare.md``) rendered to HTML by markdown-it-py."""

from __future__ import annotations

import re

from markdown_it import MarkdownIt


def _split_row(line: str, n_cols: int | None) -> list[str]:
    """Cells of a markdown table row; a ``|`` inside a cell that is not surrounded by spaces
    (``|V − V_ref|``) is kept as text when the plain split gives too many cells."""
    s = line.strip()
    s = s[1:] if s.startswith("|") else s
    s = s[:-1] if s.endswith("|") and not s.endswith("\\|") else s
    plain = [c.strip() for c in re.split(r"(?<!\\)\|", s)]
    if n_cols is None or len(plain) == n_cols:
        return plain
    spaced = [c.strip() for c in re.split(r"(?<!\\)(?<=\s)\|(?=\s)", f" {s} ")]
    cells = spaced if len(spaced) == n_cols else plain
    return (cells + [""] * n_cols)[:n_cols]


_TABLE_SEP = re.compile(r"^\|?\s*:?-{2,}:?\s*(\|\s*:?-{2,}:?\s*)*\|?\s*$")


def _escape_cell_pipes(text: str) -> str:
    """Escape the ``|`` that ``report.md`` writes inside table cells (``mean |V − V_ref|``).

    GFM tables split a row at every unescaped ``|``, which would cut such a cell in two; rows
    that split into more cells than their table has columns are rewritten with the cells of
    :func:`_split_row` (inner pipes escaped), so the library sees what the writer meant.
    """
    lines = text.splitlines()
    n_cols = None
    for i, line in enumerate(lines):
        stripped = line.strip()
        if i + 1 < len(lines) and stripped.startswith("|") and _TABLE_SEP.match(
                lines[i + 1].strip()):
            n_cols = len(_split_row(lines[i + 1], None))
        elif not stripped.startswith("|"):
            n_cols = None
        if n_cols is not None and stripped.startswith("|") and not _TABLE_SEP.match(stripped):
            if len(_split_row(line, None)) != n_cols:
                cells = [re.sub(r"(?<!\\)\|", r"\\|", c) for c in _split_row(line, n_cols)]
                lines[i] = "| " + " | ".join(cells) + " |"
    return "\n".join(lines)


#: Table cells whose text is one of these words get it as their class (the report's verdicts).
_CELL_CLASSES = ("differs", "consistent")


def _markdown_parser() -> MarkdownIt:
    """CommonMark with GFM tables; raw HTML is not interpreted (it is shown as text)."""
    return MarkdownIt("commonmark", {"html": False}).enable("table")


def _inline_md(text: str) -> str:
    """HTML of one line of inline markdown (emphasis, code, links), without a paragraph."""
    return _markdown_parser().renderInline(text)


def markdown_to_html(text: str, *, heading_offset: int = 2) -> str:
    """HTML of a markdown text such as ``report.md`` (rendered by markdown-it-py).

    CommonMark plus GFM pipe tables (with their column alignment as ``style="text-align:…"``);
    raw HTML in the text is escaped, links with unsafe schemes (``javascript:``) are not made.
    Headings are shifted down by ``heading_offset`` levels, tables get the class ``md``, and
    table cells reading "differs" or "consistent" get the classes ``differs`` / ``consistent``.

    Parameters
    ----------
    text : str
        Markdown source.
    heading_offset : int
        ``#`` becomes ``<h{1 + heading_offset}>`` (capped at h6).

    Returns
    -------
    str
        An HTML fragment.
    """
    md = _markdown_parser()
    tokens = md.parse(_escape_cell_pipes(text))
    for i, tok in enumerate(tokens):
        if tok.type in ("heading_open", "heading_close"):
            tok.tag = f"h{min(6, int(tok.tag[1]) + heading_offset)}"
        elif tok.type == "table_open":
            tok.attrSet("class", "md")
        elif tok.type in ("th_open", "td_open") and i + 1 < len(tokens):
            inline = tokens[i + 1]
            words = "".join(c.content for c in (inline.children or []) if c.type == "text")
            if words.strip() in _CELL_CLASSES:
                tok.attrs = {"class": words.strip(), **tok.attrs}
    return md.renderer.render(tokens, md.options, {})

