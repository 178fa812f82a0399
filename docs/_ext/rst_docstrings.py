"""Griffe extension for the docs build: render the library's reST docstrings as Markdown.

The docstrings are written for `help()` and the source (reST-style: ``code``, simple
tables framed by ``====  ====`` lines, ``::`` before a literal block); mkdocstrings renders
docstrings as Markdown. This rewrites the two constructs Markdown lacks, at build time only
(the source stays as it is): a simple table becomes an HTML table, and a paragraph ending
in ``::`` ends in ``:`` (the indented block after it is a Markdown code block already).
"""

from __future__ import annotations

import html
import re

import griffe

_BORDER = re.compile(r"^=+( +=+)+ *$")
_CODE = re.compile(r"``(.+?)``|`([^`]+)`")


def _inline(text: str) -> str:
    """One cell's text as HTML: escaped, with ``code`` as <code>."""
    out, last = [], 0
    for match in _CODE.finditer(text):
        out.append(html.escape(text[last : match.start()]))
        out.append(f"<code>{html.escape(match.group(1) or match.group(2))}</code>")
        last = match.end()
    out.append(html.escape(text[last:]))
    return "".join(out).replace("\n", "<br>")


def _join(old: str, new: str) -> str:
    """A cell continued on the next line; a new named term (``name``: ...) on a line of its
    own stays on a line of its own."""
    if not new:
        return old
    return f"{old}\n{new}" if re.match(r"``\w+``:", new) else f"{old} {new}".strip()


def _table(lines: list[str], border: str) -> str:
    """A two-or-more-column simple table (rows between two border lines) as HTML. A line
    whose first column is blank continues the row above; a line whose first cell runs
    past its column is a row of its own, one cell wide."""
    starts = [m.start() for m in re.finditer(r"=+", border)]
    rows: list[list[str]] = []
    for line in lines:
        if not line.strip():
            continue
        overflow = any(line[s - 1 : s].strip() for s in starts[1:] if s <= len(line))
        if overflow:
            rows.append([line.strip()])
            continue
        cells = [line[a:b].strip() for a, b in zip(starts, [*starts[1:], None], strict=True)]
        if not cells[0] and rows and len(rows[-1]) == len(cells):
            rows[-1] = [_join(old, new) for old, new in zip(rows[-1], cells, strict=True)]
        else:
            rows.append(cells)
    body = []
    for row in rows:
        if len(row) == 1:
            body.append(f'<tr><td colspan="{len(starts)}">{_inline(row[0])}</td></tr>')
        else:
            body.append("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in row) + "</tr>")
    return "<table>\n" + "\n".join(body) + "\n</table>"


def rst_to_markdown(text: str) -> str:
    """The docstring `text` with its simple tables as HTML and ``::`` paragraphs ending in
    ``:``; everything else unchanged."""
    lines = text.splitlines()
    out: list[str] = []
    i = 0
    while i < len(lines):
        line = lines[i]
        if _BORDER.match(line):
            end = next((j for j in range(i + 1, len(lines)) if lines[j] == line), None)
            if end is not None:
                out.extend(["", _table(lines[i + 1 : end], line), ""])
                i = end + 1
                continue
        if line.rstrip().endswith("::") and line.strip() != "::":
            line = line.rstrip()[:-1]
        out.append(line)
        i += 1
    return "\n".join(out)


class RstDocstrings(griffe.Extension):
    """Rewrite every docstring as it is loaded (see the module docstring)."""

    def on_instance(self, *, obj: griffe.Object, **kwargs) -> None:
        if obj.docstring is not None:
            obj.docstring.value = rst_to_markdown(obj.docstring.value)
