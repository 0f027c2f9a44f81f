"""The goal-only lookup, the other baselines, the varying-set share and calibration, on
hand-made examples."""

from __future__ import annotations

import numpy as np
import pytest

from optlib.retrieval.metrics import (
    baselines,
    calibration,
    lookup,
    modal_sets,
    top_k_sets,
    varying_share,
)


def test_modal_sets_and_ties():
    tasks = ["a", "a", "a", "b", "b"]
    needed = [{0, 1}, {0, 1}, {1}, {2, 3}, {2}]
    table = modal_sets(tasks, needed)
    assert table["a"] == frozenset({0, 1})
    assert table["b"] == frozenset({2})  # a tie: the smaller set


def test_lookup_of_an_unseen_composite_is_the_union_of_its_parts():
    table = {"a": frozenset({0}), "b": frozenset({1, 2})}
    assert lookup(table, "a+b") == frozenset({0, 1, 2})
    assert lookup(table, "a+c") is None and lookup(table, "c") is None


def test_varying_share():
    table = {"a": frozenset({0, 1})}
    tasks = ["a", "a", "a", "a", "c", "c", "c"]
    needed = [{0, 1}, {1}, {0, 1}, {0}, {5}, {5}, {6}]
    # a: 2 of 4 differ from the training set; c (never trained on): 1 of 3 from its own mode
    assert varying_share(tasks, needed, table) == pytest.approx(3 / 7)


def test_baselines_on_a_hand_made_example():
    tasks = ["a", "a", "b", "z"]
    needed = [{0, 1}, {1}, {2}, {3}]
    table = {"a": frozenset({0, 1}), "b": frozenset({2, 4})}
    out = baselines(tasks, needed, table, n_options=6, family_cols=[0, 1, 2, 3])
    look = out["goal_lookup"]
    # recall per instance: 1, 1, 1, 0 (z is unknown: nothing retrieved)
    assert look["recall"] == pytest.approx(0.75)
    assert look["mean_set"] == pytest.approx((2 + 2 + 2 + 0) / 4)
    assert look["precision"] == pytest.approx((1 + 0.5 + 0.5 + 0) / 4)
    assert look["unknown_goals"] == pytest.approx(0.25)
    assert out["all_options"]["recall"] == 1.0 and out["all_options"]["mean_set"] == 4
    assert out["full_pool"]["mean_set"] == 6
    assert out["full_pool"]["set_ratio"] == pytest.approx(6 / 1.25)


def test_top_k_sets_equal_sizes():
    logits = np.array([[3.0, 1.0, 2.0, -1.0], [0.0, 0.0, 5.0, 1.0]])
    assert top_k_sets(logits, [2, 1]) == [{0, 2}, {2}]
    assert top_k_sets(logits, [0, 3]) == [set(), {2, 3, 0}]


def test_calibration():
    # affinities 0.9 with 9 of 10 positive, 0.1 with 1 of 10: perfectly calibrated
    logit = np.log(9.0)
    logits = np.array([logit] * 10 + [-logit] * 10, dtype=np.float32)[None]
    labels = np.array([1] * 9 + [0] + [1] + [0] * 9, dtype=np.float32)[None]
    cal = calibration(logits, labels)
    assert cal["ece"] == pytest.approx(0.0, abs=1e-6)
    # all at 0.9 but none positive: off by 0.9
    cal = calibration(np.full((1, 4), logit, np.float32), np.zeros((1, 4), np.float32))
    assert cal["ece"] == pytest.approx(0.9, abs=1e-6) and cal["mce"] == pytest.approx(0.9)
    assert [b[2] for b in cal["bins"]] == [4]


def test_realistic_library_composition():
    from optlib.envs.catalog import family
    from optlib.retrieval.scale import _realistic_library

    api = family("craftworld")
    rows = _realistic_library(api, 1000, np.random.default_rng(0))
    assert len(rows) == 1000 and len({r["ref"] for r in rows}) == 1000
    kinds = {k: sum(r["kind"] == k for r in rows) for k in {r["kind"] for r in rows}}
    assert kinds["pre-encoded"] == 15 and kinds["older"] == 15 and kinds["annexed"] == 30
    assert kinds["other-family"] == len(family("kitchen").option_names())
    assert kinds["perturbed"] == 1000 - 60 - kinds["other-family"]
    real = set(api.option_names())
    assert all(r["role"] in real for r in rows if r["kind"] != "other-family")
    # an older version is version 1 of the name whose current version (2) is pre-encoded
    older = {r["ref"] for r in rows if r["kind"] == "older"}
    assert older == {f"{n}@1" for n in real}
    assert {r["ref"] for r in rows if r["kind"] == "pre-encoded"} == {f"{n}@2" for n in real}
