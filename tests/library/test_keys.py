"""Keys of an index (one float32 matrix) and the query-network weights of an index."""

from __future__ import annotations

import numpy as np
import pytest

from optlib.core.errors import InvalidInputError, NotFoundError
from optlib.library import OptionLibrary


def test_keys_round_trip_as_one_matrix(filled):
    with OptionLibrary.open(filled) as lib:
        lib.set_keys("craft", {"get_wood@1": [1, 2, 3], "make_plank": np.array([4.0, 5, 6])})
        refs, mat = lib.keys("craft")
        assert refs == ["get_wood@1", "make_plank@1"]
        assert mat.dtype == np.float32 and mat.shape == (2, 3)
        np.testing.assert_array_equal(mat, [[1, 2, 3], [4, 5, 6]])
        mat /= 2  # writable
        # replacing one option's key leaves the others
        lib.set_keys("craft", {"get_wood": np.zeros(3), "get_wood@1": np.full(3, 9.0)})
        refs, mat = lib.keys("craft")
        assert refs == ["get_wood@1", "get_wood@2", "make_plank@1"]
        np.testing.assert_array_equal(mat[0], [9, 9, 9])
        assert lib.indexes()[0]["n_keys"] == 3 and lib.indexes()[0]["env"] == "craftworld"
        assert lib.delete_keys("craft", ["get_wood@2"]) == 1
        assert lib.keys("craft")[0] == ["get_wood@1", "make_plank@1"]


@pytest.mark.parametrize(
    ("keys", "match"),
    [
        ({"get_wood@1": np.zeros(3), "make_plank": np.zeros(4)}, "dim"),
        ({"get_wood@1": np.zeros(5)}, "dim 5"),  # index already has dim 3
        ({"get_wood@1": np.zeros((3, 1))}, "1-D"),
        ({"get_wood@1": np.array([np.nan, 0, 0])}, "NaN"),
        ({"get_wood@1": np.array(["a", "b", "c"])}, "numeric"),
        ({"nosuch": np.zeros(3)}, "unknown option"),
        ({"bad ref": np.zeros(3)}, "malformed"),
    ],
)
def test_bad_keys_change_nothing(filled, keys, match):
    with OptionLibrary.open(filled) as lib:
        lib.set_keys("craft", {"pickup_mug": np.ones(3)})
        with pytest.raises((InvalidInputError, NotFoundError), match=match):
            lib.set_keys("craft", keys)
        refs, mat = lib.keys("craft")
        assert refs == ["pickup_mug@1"] and mat.tolist() == [[1, 1, 1]]


def test_unknown_index(lib):
    with pytest.raises(NotFoundError, match="unknown index"):
        lib.keys("nope")


def test_many_keys_resolve_in_bulk(lib):
    with lib.transaction():
        for i in range(300):
            lib.add(f"o{i}", env="e", kind="neural")
    rng = np.random.default_rng(1)
    want = rng.standard_normal((300, 8)).astype(np.float32)
    lib.set_keys("big", {f"o{i}": want[i] for i in range(300)})
    refs, mat = lib.keys("big")
    assert refs == [f"o{i}@1" for i in range(300)]
    np.testing.assert_array_equal(mat, want)
    with pytest.raises(NotFoundError):
        lib.set_keys("big", {**{f"o{i}": want[i] for i in range(100)}, "o999": want[0]})


def test_save_and_load_index(filled):
    with OptionLibrary.open(filled) as lib:
        run = lib.add_run(kind="index", env="craftworld", task=None, config={"dim": 3})
        w = {
            "fc.weight": np.ones((3, 5), dtype=np.float32),
            "fc.bias": np.zeros(3, dtype=np.float32),
        }
        lib.save_index(
            "craft",
            env="craftworld",
            dim=3,
            weights=w,
            config={"hidden": 5},
            metrics={"acc": 0.9},
            run_id=run,
        )
        meta, got = lib.load_index("craft")
        assert (
            meta["dim"] == 3 and meta["config"] == {"hidden": 5} and meta["metrics"] == {"acc": 0.9}
        )
        assert meta["run_id"] == run and meta["env"] == "craftworld" and meta["has_weights"]
        np.testing.assert_array_equal(got["fc.weight"], w["fc.weight"])
        lib.set_keys("craft", {"get_wood": np.ones(3)})
        with pytest.raises(InvalidInputError, match="dim"):
            lib.save_index("craft", env="craftworld", dim=4, weights=w, config={})
        with pytest.raises(InvalidInputError, match="NaN"):
            lib.save_index(
                "craft", env="craftworld", dim=3, weights={"w": np.array([np.nan])}, config={}
            )
        with pytest.raises(NotFoundError, match="run"):
            lib.save_index("craft", env="craftworld", dim=3, weights=w, config={}, run_id=999)
        assert lib.load_index("craft")[0]["metrics"] == {"acc": 0.9}
        assert [m["name"] for m in lib.indexes()] == ["craft"]


def test_keys_inside_a_transaction_and_row_by_row(filled, monkeypatch):
    with OptionLibrary.open(filled) as lib:
        with lib.transaction():
            lib.set_keys("craft", {"get_wood@1": np.zeros(2), "get_wood@2": np.array([0.0, 1.0])})
            refs, mat = lib.keys("craft")  # sees its own uncommitted keys
            assert refs == ["get_wood@1", "get_wood@2"]
        fast = lib.keys("craft")
        monkeypatch.setattr(OptionLibrary, "_KEYS_CONCAT_LIMIT", 0)  # the path for huge indexes
        slow = lib.keys("craft")
        assert fast[0] == slow[0] and np.array_equal(fast[1], slow[1])
        assert slow[1].flags.writeable and fast[1].flags.writeable
        lib.delete_keys("craft", ["get_wood@1", "get_wood@2"])
        refs, mat = lib.keys("craft")
        assert refs == [] and mat.shape == (0, 2)
