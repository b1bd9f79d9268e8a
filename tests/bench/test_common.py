"""bench.common.md_table, the one Markdown table the benches report through: a header row, the
separator (`---`, or `---:` for a right-aligned column), then one row per list of cells."""

from __future__ import annotations

import pytest

from bench.common import md_table


def test_header_separator_and_rows_cells_as_given():
    table = md_table(
        ["arm", "solved", "median"], [["kuka", "99.90%", "0.011 ms"], ["panda", 3, ""]]
    )
    assert table.splitlines() == [
        "| arm | solved | median |",
        "|---|---|---|",
        "| kuka | 99.90% | 0.011 ms |",
        "| panda | 3 |  |",  # a number is str()-ed; an empty cell stays empty
    ]


def test_no_rows_is_the_header_and_the_separator():
    assert md_table(["a", "b"], []) == "| a | b |\n|---|---|"


def test_align_right_gives_the_column_a_colon():
    table = md_table(
        ["stage", "p50", "note"], [["ik", "0.42", "–"]], align=["left", "right", "left"]
    )
    assert table.splitlines()[1] == "|---|---:|---|"
    assert table.splitlines()[2] == "| ik | 0.42 | – |"  # the cells do not change


def test_align_none_is_every_column_left():
    rows = [["1", "2"]]
    assert md_table(["x", "y"], rows, align=None) == md_table(["x", "y"], rows, ["left", "left"])


def test_align_needs_one_entry_per_column():
    with pytest.raises(ValueError, match="2 alignments for 3 columns"):
        md_table(["a", "b", "c"], [], align=["left", "right"])
