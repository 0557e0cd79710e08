"""Tables of results, built once and written as Markdown (stdout, ``--markdown``, results.md) or HTML (the
report's page).

A `Table` is a header, rows of text cells, a column alignment and an optional caption. A summary is a list of
blocks, each a `Table` or a line of text (`Block`): `markdown` and `html` write the same blocks in either form.

- Markdown: a pipe table (``|`` in a cell written ``\\|``), the rule ``---`` for a left and ``---:`` for a
  right-aligned column; a caption is a line above the table. Blocks are separated by a blank line.
- HTML: ``<table>`` with one ``<tr>`` a line, every text escaped; a caption is the table's ``<caption>``. A
  column keeping the default alignment (the first column left, the others right, as the report's style sheet
  sets them) carries no style of its own; any other alignment is stated on its cells. ``classes`` gives a body
  cell an HTML class (e.g. ``fail``), which Markdown has no use for. A line of text is a ``<p>``.
"""

from __future__ import annotations

import html as _html
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

ALIGNMENTS = ("left", "right")


@dataclass(frozen=True)
class Table:
    header: Sequence[str]
    rows: Sequence[Sequence[str]]
    align: Sequence[str] = ()  # per column "left" | "right"; () = the first column left, the others right
    caption: str | None = None
    classes: Mapping[tuple[int, int], str] = field(default_factory=dict)  # (row, column) -> HTML class

    def __post_init__(self) -> None:
        n = len(self.header)
        for i, row in enumerate(self.rows):
            if len(row) != n:
                raise ValueError(f"table row {i} has {len(row)} cells, the header {n}")
        if self.align and (len(self.align) != n or any(a not in ALIGNMENTS for a in self.align)):
            raise ValueError(f"align must give one of {ALIGNMENTS} for each of the {n} columns")

    def alignments(self) -> list[str]:
        """Each column's alignment ("left" or "right")."""
        return list(self.align) if self.align else _default_alignments(len(self.header))

    def markdown(self) -> str:
        """The table as a Markdown pipe table (with its caption as a line above it), ending in a newline."""
        rule = "|" + "".join("---|" if a == "left" else "---:|" for a in self.alignments())
        lines = [_markdown_row(self.header), rule, *(_markdown_row(row) for row in self.rows)]
        caption = f"{self.caption}\n\n" if self.caption is not None else ""
        return caption + "\n".join(lines) + "\n"

    def html(self) -> str:
        """The table as an HTML ``<table>`` (every text escaped)."""
        styles = [
            "" if a == d else f' style="text-align: {a}"'
            for a, d in zip(self.alignments(), _default_alignments(len(self.header)), strict=True)
        ]
        lines = ["<table>"]
        if self.caption is not None:
            lines.append(f"<caption>{_html.escape(self.caption)}</caption>")
        head = "".join(
            f"<th{s}>{_html.escape(text)}</th>" for s, text in zip(styles, self.header, strict=True)
        )
        lines.append(f"<tr>{head}</tr>")
        for i, row in enumerate(self.rows):
            cells = []
            for j, (style, text) in enumerate(zip(styles, row, strict=True)):
                css = self.classes.get((i, j))
                attributes = (f' class="{_html.escape(css)}"' if css else "") + style
                cells.append(f"<td{attributes}>{_html.escape(text)}</td>")
            lines.append("<tr>" + "".join(cells) + "</tr>")
        lines.append("</table>")
        return "\n".join(lines)


Block = Table | str  # a table, or a line of text


def markdown(blocks: Sequence[Block]) -> str:
    """The blocks as Markdown, separated by blank lines, ending in a newline."""
    return "\n".join(b.markdown() if isinstance(b, Table) else b + "\n" for b in blocks)


def html(blocks: Sequence[Block]) -> str:
    """The blocks as HTML: tables and ``<p>`` lines, one a line."""
    return "\n".join(b.html() if isinstance(b, Table) else f"<p>{_html.escape(b)}</p>" for b in blocks)


def _default_alignments(n: int) -> list[str]:
    return ["left"] + ["right"] * (n - 1) if n else []


def _markdown_row(cells: Sequence[str]) -> str:
    return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"


__all__ = ["ALIGNMENTS", "Block", "Table", "html", "markdown"]
