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


def _count(tree: dict) -> int:
    n, stack = 0, [tree]
    while stack:
        node = stack.pop()
        n += 1
        stack.extend(node["parents"])
    return n


def test_shared_ancestors_are_expanded_once(lib):
    # before: two parents per generation doubled the tree each generation (da23: 2**24 nodes;
    # `optlib show` and `lineage` ran for minutes and gigabytes)
    lib.add("a0", env="e", kind="neural")
    lib.add("b0", env="e", kind="neural")
    for i in range(1, 40):
        for n in ("a", "b"):
            lib.add(
                f"{n}{i}", env="e", kind="neural", lineage={"parents": [f"a{i - 1}", f"b{i - 1}"]}
            )
    tree = lib.lineage("a39")
    assert _count(tree) == 1 + 2 * 39 + 2 * 38  # each option once, each later meeting a stub
    second = tree["parents"][1]  # b38: its parents were met under a38
    assert [p.get("repeat") for p in second["parents"]] == [True, True]
    assert tree["parents"][0]["lineage"]["parents"] == ["a37@1", "b37@1"]
    assert lib.lineage_record("a39")["parents"] == ["a38@1", "b38@1"]


def test_a_chain_of_thousands_of_generations(lib):
    # before: past ~990 generations a RecursionError, reported as "parents is not valid JSON
    # (the file was edited outside optlib)"
    lib.add("c0", env="e", kind="neural")
    with lib.transaction():
        for i in range(1, 2500):
            lib.add(f"c{i}", env="e", kind="neural", lineage={"parents": [f"c{i - 1}"]})
    tree = lib.lineage("c2499")
    assert _count(tree) == 2500
    node = tree
    while node["parents"]:
        node = node["parents"][0]
    assert node["ref"] == "c0@1"
