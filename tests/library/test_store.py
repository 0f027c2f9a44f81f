"""Options, versions, refs, aliases and find: the core of the store."""

from __future__ import annotations

import sqlite3

import pytest

from optlib.core.errors import InvalidInputError, NotFoundError
from optlib.library import OptionLibrary, OptionRecord, parse_ref


def test_versions_are_sequential_and_latest_moves(lib):
    a = lib.add("get_wood", env="craftworld", kind="scripted", initiation={"near": "tree"})
    b = lib.add("get_wood", env="craftworld", kind="neural")
    assert (a.version, b.version) == (1, 2)
    assert a.ref == "get_wood@1" and isinstance(a, OptionRecord)
    assert lib.get("get_wood").ref == "get_wood@2"
    assert lib.get("get_wood@latest") == lib.get("get_wood@2")
    got = lib.get("get_wood@1")
    assert got == a and got.initiation == {"near": "tree"} and got.kind == "scripted"


def test_records_round_trip_every_field(lib):
    rec = lib.add(
        "pickup_mug",
        env="kitchen",
        kind="neural",
        description="grasp the mug",
        abstraction="egocentric",
        abstraction_params={"radius": 2},
        action_space={"type": "discrete", "n": 6},
        initiation={"holding": None},
        termination={"holding": "mug"},
        tags=["grasp", "kitchen", "grasp"],
        metadata={"note": "x"},
    )
    assert rec.tags == ("grasp", "kitchen")  # duplicates dropped, order kept
    assert lib.get(rec.ref) == rec
    assert rec.to_dict()["ref"] == "pickup_mug@1"
    assert {rec, lib.get("pickup_mug")} == {rec}  # records are hashable despite dict fields


def test_find_filters_and_latest_only(filled):
    with OptionLibrary.open(filled) as lib:
        assert [r.ref for r in lib.find()] == ["get_wood@2", "make_plank@1", "pickup_mug@1"]
        assert [r.ref for r in lib.find(all_versions=True, env="craftworld")] == [
            "get_wood@1",
            "get_wood@2",
            "make_plank@1",
        ]
        assert [r.ref for r in lib.find(kind="teleport")] == ["pickup_mug@1"]
        assert [r.ref for r in lib.find(tag="resource", all_versions=True)] == [
            "get_wood@1",
            "get_wood@2",
        ]
        assert lib.find(env="nowhere") == []
        with pytest.raises(InvalidInputError, match="kind"):
            lib.find(kind="magic")


def test_aliases_move_and_resolve(filled):
    with OptionLibrary.open(filled) as lib:
        lib.set_alias("get_wood@1", "stable")
        assert lib.get("get_wood@stable").version == 1
        lib.set_alias("get_wood@2", "stable")
        assert lib.get("get_wood@stable").version == 2
        assert {a["alias"] for a in lib.aliases("get_wood@2")} == {"latest", "stable"}
        lib.add("get_wood", env="craftworld", kind="neural")
        assert lib.get("get_wood").version == 3 and lib.get("get_wood@stable").version == 2
        with pytest.raises(InvalidInputError, match="alias"):
            lib.set_alias("get_wood", "7")  # a number would read as a version
        with pytest.raises(NotFoundError):
            lib.set_alias("nope", "stable")


@pytest.mark.parametrize(
    ("ref", "error"),
    [
        ("", InvalidInputError),
        ("a@", InvalidInputError),
        ("a@0", InvalidInputError),
        ("a b", InvalidInputError),
        ("@3", InvalidInputError),
        ("a@1@2", InvalidInputError),
        ("get_wood@9", NotFoundError),
        ("get_wood@nosuch", NotFoundError),
        ("unknown", NotFoundError),
    ],
)
def test_bad_refs(filled, ref, error):
    with OptionLibrary.open(filled) as lib, pytest.raises(error):
        lib.get(ref)


def test_parse_ref():
    assert parse_ref("a") == ("a", None, "latest")
    assert parse_ref("a@12") == ("a", 12, None)
    assert parse_ref("a@best") == ("a", None, "best")


@pytest.mark.parametrize(
    "kwargs",
    [
        {"name": "bad name"},
        {"name": "x@1"},
        {"name": ""},
        {"kind": "magic"},
        {"env": ""},
        {"tags": "single-string"},
        {"tags": [""]},
        {"metadata": {"x": float("nan")}},
        {"initiation": ["not", "a", "dict"]},
        {"metadata": {"x": object()}},
        {"lineage": {"parents": ["nosuch"]}},
        {"lineage": {"run_id": 99}},
        {"lineage": {"seed": "seven"}},
        {"lineage": {"steps": -1}},
    ],
)
def test_bad_add_writes_nothing(lib, kwargs):
    args = {"name": "opt", "env": "craftworld", "kind": "neural", **kwargs}
    name = args.pop("name")
    with pytest.raises((InvalidInputError, NotFoundError)):
        lib.add(name, **args)
    assert lib.count() == 0 and lib.aliases() == []


def test_name_belongs_to_one_env(lib):
    lib.add("noop", env="craftworld", kind="scripted")
    with pytest.raises(InvalidInputError, match="belongs to env"):
        lib.add("noop", env="kitchen", kind="scripted")
    assert lib.count() == 1


def test_versions_are_immutable_in_sql(filled):
    conn = sqlite3.connect(filled)
    with pytest.raises(sqlite3.IntegrityError, match="immutable"):
        conn.execute("UPDATE options SET kind = 'neural' WHERE name = 'get_wood' AND version = 1")
    conn.close()


def test_transaction_groups_and_rolls_back(lib):
    with pytest.raises(RuntimeError):
        with lib.transaction():
            lib.add("a", env="e", kind="neural")
            lib.add("b", env="e", kind="neural")
            raise RuntimeError("boom")
    assert lib.count() == 0
    with lib.transaction():
        lib.add("a", env="e", kind="neural")
        with lib.transaction():  # nested: joins the outer transaction
            lib.add("b", env="e", kind="neural")
        try:
            with lib.transaction():
                lib.add("c", env="e", kind="neural")
                raise ValueError
        except ValueError:
            pass  # only the inner block is undone
    assert [r.name for r in lib.find()] == ["a", "b"]


def test_versions_listing(filled):
    with OptionLibrary.open(filled) as lib:
        assert [r.version for r in lib.versions("get_wood")] == [1, 2]
        with pytest.raises(NotFoundError):
            lib.versions("nope")
        assert lib.exists("get_wood@2") and not lib.exists("get_wood@3")


def test_error_messages_are_one_line_and_name_the_thing(filled):
    import numpy as np

    from optlib.core.errors import OptlibError

    with OptionLibrary.open(filled) as lib:
        lib.set_keys("craft", {"get_wood": np.zeros(3)})
        cases = [
            (lambda: lib.get("nosuch"), "nosuch"),
            (lambda: lib.get("get_wood@9"), "get_wood@9"),
            (lambda: lib.get("bad ref"), "bad ref"),
            (lambda: lib.set_keys("craft", {"make_plank": np.zeros(4)}), "craft"),
            (
                lambda: lib.add("x", env="e", kind="neural", weights={"w": np.array([np.nan])}),
                "'w'",
            ),
            (lambda: lib.keys("nope"), "nope"),
            (lambda: lib.get_run(42), "42"),
            (lambda: lib.weights("pickup_mug"), "pickup_mug@1"),
        ]
        for call, thing in cases:
            with pytest.raises(OptlibError) as info:
                call()
            msg = str(info.value)
            assert "\n" not in msg and thing in msg, msg
            assert info.value.exit_code == 2


def test_an_unknown_name_points_at_the_names_an_annex_split_it_into(tmp_path):
    with OptionLibrary.open(tmp_path / "lib.db", create=True) as lib:
        for name in ("make_plank_1", "make_plank_2", "make_planks", "make_plankX1"):
            lib.add(name, env="e", kind="scripted")
        with pytest.raises(NotFoundError, match=r"did you mean make_plank_1, make_plank_2\?\)$"):
            lib.get("make_plank")
        with pytest.raises(NotFoundError, match=r"in .*lib\.db\)$"):  # nothing like it: no hint
            lib.versions("make_plan")
