"""Lineage: parents resolved to exact versions, a tree with parents as subtrees."""

from __future__ import annotations

from optlib.library import OptionLibrary


def test_lineage_tree(filled):
    with OptionLibrary.open(filled) as lib:
        tree = lib.lineage("make_plank")
        assert tree["ref"] == "make_plank@1"
        assert tree["lineage"]["parents"] == ["get_wood@1", "get_wood@2"]
        assert tree["lineage"]["steps"] == 900 and tree["lineage"]["task"] == "plank"
        assert [p["ref"] for p in tree["parents"]] == ["get_wood@1", "get_wood@2"]
        v2 = tree["parents"][1]
        assert v2["lineage"]["seed"] == 7 and v2["lineage"]["run_id"] == 1
        assert [p["ref"] for p in v2["parents"]] == ["get_wood@1"]
        assert tree["parents"][0]["parents"] == []


def test_parents_are_pinned_versions(lib):
    lib.add("a", env="e", kind="neural")
    lib.add("b", env="e", kind="neural", lineage={"parents": ["a"], "custom": {"x": 1}})
    lib.add("a", env="e", kind="neural")  # a moves on; b's parent stays a@1
    lin = lib.lineage("b")
    assert lin["lineage"]["parents"] == ["a@1"] and lin["lineage"]["custom"] == {"x": 1}
    assert lin["lineage"]["code_version"]
