"""The distractor experiment: rows per library size, distractors counted, bad input."""

import pytest

from optlib.core.errors import InvalidInputError
from optlib.retrieval.scale import scale_experiment

TINY = dict(tasks=80, epochs=3, eval_tasks=20, hidden=(32,))


def test_random_distractors_rows():
    res = scale_experiment("craftworld", sizes=(10, 15, 60), kind="random", **TINY)
    assert res["skipped"] == [10] and res["options"] == 15
    sizes = {(r["size"], r["split"]) for r in res["rows"]}
    assert sizes == {(s, sp) for s in (15, 60) for sp in ("unseen_seeds", "unseen_combos")}
    for r in res["rows"]:
        assert r["distractors"] == r["size"] - 15
        assert 0.0 <= r["distractors_retrieved"] <= r["mean_set"]
        assert 0.0 <= r["recall"] <= 1.0


def test_perturbed_copies_inserted_then_trained():
    res = scale_experiment("craftworld", sizes=(45,), kind="copies", **TINY)
    stages = [r["stage"] for r in res["rows"] if r["size"] == 45]
    assert stages.count("inserted") == 2 and stages.count("trained") == 2
    inserted = [r for r in res["rows"] if r["stage"] == "inserted"]
    # near-duplicates of the real keys, untrained, crowd into the retrieved sets
    assert max(r["distractors_retrieved"] for r in inserted) > 0


def test_bad_input():
    with pytest.raises(InvalidInputError, match="kind"):
        scale_experiment("craftworld", kind="clones")
    with pytest.raises(InvalidInputError, match="sizes"):
        scale_experiment("craftworld", sizes=(0,))


def test_realistic_library_through_retrieve():
    from optlib.retrieval.scale import realistic_experiment

    res = realistic_experiment(
        "craftworld", size=70, tasks=150, epochs=4, eval_tasks=12, hidden=(32,), key_epochs=40
    )
    stages = [(r["stage"], r["split"]) for r in res["rows"]]
    assert stages == [
        (s, sp)
        for s in ("inserted", "inserted+roles", "trained")
        for sp in ("unseen_seeds", "unseen_combos")
    ]
    kinds = res["kinds"]
    assert kinds["pre-encoded"] == 15 and kinds["older"] == 15 and sum(kinds.values()) == 70
    # every option's role is accounted for; the older versions share their name's
    g = res["grouping"]
    assert all(
        sum(v[k] for k in ("right", "wrong", "alone")) == kinds[kind] for kind, v in g.items()
    )
    assert g["older"]["right"] == 15 and g["pre-encoded"]["right"] == 15
    by = {(r["stage"], r["split"]): r for r in res["rows"]}
    for sp in ("unseen_seeds", "unseen_combos"):
        flat, roles = by[("inserted", sp)], by[("inserted+roles", sp)]
        assert roles["redundant"] <= flat["redundant"] and roles["mean_set"] <= flat["mean_set"]
        assert flat["redundant"] > 0  # copies and older versions all come back without roles
        for r in (flat, roles, by[("trained", sp)]):
            assert 0.0 <= r["recall"] <= 1.0 and 0.0 <= r["redundant"] <= r["mean_set"]
