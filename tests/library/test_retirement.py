"""Retired options: out of every listing, kept in the file, ``latest`` following service, bad
input refused with nothing changed, init leaving a retired pre-encoded option retired, and the
migration from schema 4 (a file of the last schema reads as before)."""

from __future__ import annotations

import numpy as np
import pytest

from optlib.core.errors import InvalidInputError, NotFoundError
from optlib.library import OptionLibrary, ReadOnlyError
from optlib.library.builtins import register_options
from optlib.library.retirement import MAX_REASON

from .conftest import older_file, open_migrated, snapshot


def refs(recs) -> list[str]:
    return [r.ref for r in recs]


def test_a_retired_version_leaves_the_listings_and_stays_in_the_file(filled):
    with OptionLibrary.open(filled) as lib:
        out = lib.retire("make_plank", reason="fails from random starts")
        assert out["ref"] == "make_plank@1" and out["reason"] == "fails from random starts"
        assert out["latest"] == "make_plank@1"  # no other version: the name is out of service
        assert refs(lib.find()) == ["get_wood@2", "pickup_mug@1"]
        assert "make_plank@1" not in refs(lib.find(all_versions=True))
        assert "make_plank@1" in refs(lib.find(all_versions=True, include_retired=True))
        # what was measured with it can still be read and rerun
        assert lib.get("make_plank").ref == "make_plank@1"
        assert lib.weights("make_plank@1")["w"].tolist() == [[1.0, 1.0], [1.0, 1.0]]
        assert lib.lineage_record("make_plank@1")["parents"] == ["get_wood@1", "get_wood@2"]
        assert refs(lib.versions("make_plank")) == ["make_plank@1"]
        assert lib.retirements() == {
            "make_plank@1": {"reason": "fails from random starts", "retired_at": out["retired_at"]}
        }
        assert lib.retirements(["get_wood@2"]) == {}
        assert lib.verify() == []


def test_latest_follows_service(filled):
    with OptionLibrary.open(filled) as lib:
        assert lib.retire("get_wood")["latest"] == "get_wood@1"  # @2 out: @1 is the newest left
        assert lib.resolve("get_wood") == "get_wood@1"
        assert refs(lib.find(name="get_wood")) == ["get_wood@1"]
        assert lib.unretire("get_wood@2")["latest"] == "get_wood@2"  # back, and the newest
        assert lib.retire("get_wood@1")["latest"] == "get_wood@2"  # an older one: latest stays
        assert refs(lib.find(name="get_wood", all_versions=True)) == ["get_wood@2"]
        lib.retire("get_wood@2")
        assert lib.resolve("get_wood") == "get_wood@2"  # none in service: latest stays
        assert lib.find(name="get_wood") == []
        new = lib.add("get_wood", env="craftworld", kind="scripted")  # a new version serves
        assert new.ref == "get_wood@3" and refs(lib.find(name="get_wood")) == ["get_wood@3"]


def test_retire_twice_unretire_in_service_and_bad_input_change_nothing(filled):
    with OptionLibrary.open(filled) as lib:
        lib.retire("get_wood@1", reason="old")
    before = snapshot(filled)
    with OptionLibrary.open(filled) as lib:
        with pytest.raises(InvalidInputError, match="already retired"):
            lib.retire("get_wood@1", reason="again")
        with pytest.raises(InvalidInputError, match="is not retired"):
            lib.unretire("get_wood@2")
        with pytest.raises(NotFoundError):
            lib.retire("get_wood@9")
        with pytest.raises(NotFoundError):
            lib.retire("nope")
        for bad in (None, 3, "x" * (MAX_REASON + 1), "\udc80"):
            with pytest.raises(InvalidInputError, match="reason"):
                lib.retire("get_wood@2", reason=bad)
    assert snapshot(filled) == before


def test_a_read_only_library_refuses_to_retire(filled):
    with OptionLibrary.open(filled, readonly=True) as ro:
        assert ro.retirements() == {}
        with pytest.raises(ReadOnlyError):
            ro.retire("get_wood")
        with pytest.raises(ReadOnlyError):
            ro.unretire("get_wood")


def test_init_leaves_a_retired_pre_encoded_option_retired(db_file):
    spec = ("craftworld", {"name": "get_wood", "kind": "scripted"})
    with OptionLibrary.open(db_file) as lib:
        assert register_options(lib, [spec]) == 1
        lib.retire("get_wood")
        assert register_options(lib, [spec]) == 0
        assert refs(lib.versions("get_wood")) == ["get_wood@1"] and lib.find() == []


def test_schema_4_file_is_migrated_and_reads_as_before(db_file):
    db = older_file(db_file, "0005_retirements")
    for v in (1, 2):
        db.execute(
            "INSERT INTO options (name, version, env, kind, created_at) "
            f"VALUES ('get_wood', {v}, 'craftworld', 'scripted', 'then')"
        )
    db.execute(
        "INSERT INTO aliases (name, alias, option_id, updated_at) "
        "VALUES ('get_wood', 'latest', 2, 'then')"
    )
    db.execute(
        "INSERT INTO option_roles (option_id, role, source, updated_at) "
        "VALUES (1, 'chop', 'declared', 'then')"
    )
    db.close()
    with open_migrated(db_file, 4) as lib:
        assert refs(lib.find()) == ["get_wood@2"] and lib.retirements() == {}
        assert lib.roles(["get_wood@1"]) == {"get_wood@1": "chop"}
        assert lib.retire("get_wood")["latest"] == "get_wood@1"


def test_retired_options_keep_their_keys_and_roles(filled):
    with OptionLibrary.open(filled) as lib:
        lib.set_keys("idx", {"get_wood@2": np.ones(2), "make_plank@1": np.zeros(2)})
        lib.set_role("make_plank@1", "plank")
        lib.retire("make_plank")
        assert sorted(lib.keys("idx")[0]) == ["get_wood@2", "make_plank@1"]
        assert lib.roles(["make_plank@1"]) == {"make_plank@1": "plank"}
