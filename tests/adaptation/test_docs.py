"""docs/adaptation.md stays true to the code: the config table and the segment tensors."""

from __future__ import annotations

from pathlib import Path

from optlib.adaptation.config import SECTIONS, config_table_markdown, field_docs, field_names

DOC = Path(__file__).resolve().parents[2] / "docs" / "adaptation.md"


def test_config_table_matches_the_dataclass():
    text = DOC.read_text()
    start, end = "<!-- config-table:start -->\n", "\n<!-- config-table:end -->"
    table = text[text.index(start) + len(start) : text.index(end)]
    assert table == config_table_markdown(), "regenerate the table with config_table_markdown()"


def test_every_config_field_has_a_docstring():
    docs = field_docs()
    missing = [f for f in [*field_names(), *SECTIONS] if not docs.get(f)]
    assert not missing, missing
    assert all(cls.__doc__ for cls in SECTIONS.values())


def test_segment_tensors_are_documented():
    text = DOC.read_text()
    for name in ("start_obs", "end_obs", "lengths", "next_option", "success", "episode"):
        assert f"| `{name}` |" in text, name


def test_experiments_doc_lists_every_table2_row_with_the_thesis_figure():
    from optlib.adaptation.experiments import TABLE2

    text = (DOC.parent / "experiments.md").read_text()
    table = text[text.index("## Table 2") : text.index("### Why")]
    cells = {
        line.split("|")[1].strip(): line.split("|")[2].strip()
        for line in table.splitlines()
        if line.startswith("| ") and line.count("|") > 3
    }
    for row in TABLE2:
        assert row.label in cells, row.label
        assert float(cells[row.label]) == row.thesis, row.label


def test_tuned_preset_is_documented_as_it_is():
    import re

    from optlib.adaptation.config import PRESETS

    def parse(text: str):
        return (
            {"true": True, "false": False}.get(text) if text in ("true", "false") else float(text)
        )

    tuned = PRESETS["tuned"]
    for page in ("experiments.md", "adaptation.md"):
        text = (DOC.parent / page).read_text()
        # the paragraph(s) that spell the whole preset out
        spelled = [p for p in text.split("\n\n") if all(f"`{k} = " in p for k in tuned)]
        assert spelled, page
        for para in spelled:
            for key, value in tuned.items():
                found = re.findall(rf"`{key} = ([^`]+)`", para)
                assert [parse(v) for v in found] == [value], (page, key, found)
