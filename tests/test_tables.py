"""logs.tables: one table written as Markdown (stdout, --markdown) and as HTML (the report's page)."""

from __future__ import annotations

import pytest

from logs import tables
from logs.tables import Table


def test_the_same_blocks_as_markdown_and_html_with_escaping():
    blocks = [Table(["metric", "a|b"], [["x<y", "1"]]), "status: ok 3"]
    assert tables.markdown(blocks) == "| metric | a\\|b |\n|---|---:|\n| x<y | 1 |\n\nstatus: ok 3\n"
    page = tables.html(blocks)
    assert page == (
        "<table>\n<tr><th>metric</th><th>a|b</th></tr>\n<tr><td>x&lt;y</td><td>1</td></tr>\n</table>\n"
        "<p>status: ok 3</p>"
    )


def test_alignment_caption_and_cell_classes():
    table = Table(
        ["preset", "refiner", "queries"],
        [["small", "adam & co", "5"]],
        align=["left", "left", "right"],
        caption='2 "uncertain" queries',
        classes={(0, 1): "fail"},
    )
    assert table.markdown() == (
        '2 "uncertain" queries\n\n| preset | refiner | queries |\n|---|---|---:|\n| small | adam & co | 5 |\n'
    )
    # The default alignment (first column left, the others right) is the page's style sheet; others are stated.
    assert table.html() == (
        "<table>\n<caption>2 &quot;uncertain&quot; queries</caption>\n"
        '<tr><th>preset</th><th style="text-align: left">refiner</th><th>queries</th></tr>\n'
        '<tr><td>small</td><td class="fail" style="text-align: left">adam &amp; co</td><td>5</td></tr>\n'
        "</table>"
    )
    assert table.alignments() == ["left", "left", "right"]
    assert Table(["a", "b", "c"], []).alignments() == ["left", "right", "right"]


def test_malformed_tables_are_refused():
    with pytest.raises(ValueError, match="row 0 has 1 cells"):
        Table(["a", "b"], [["x"]])
    with pytest.raises(ValueError, match="align"):
        Table(["a", "b"], [], align=["left", "middle"])
