"""The index fitted on real envs and stored in a real library: held-out figures (small budget,
loose bounds), storage, retrieval, bad input, continual key fitting, usage labels."""

import numpy as np
import pytest

from optlib.core.errors import InvalidInputError, NotFoundError
from optlib.library import OptionLibrary
from optlib.retrieval.index import fit_index, load_index, retrieve
from optlib.retrieval.keys import fit_option_key, rehearsal_pairs
from optlib.retrieval.query import Retrieved
from optlib.retrieval.usage import UsageLabel, add_usage_labels, usage_labels

SMALL = dict(tasks=600, epochs=20, eval_tasks=100, seed=0, hidden=(256, 256))


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    path = tmp_path_factory.mktemp("idx") / "lib.db"
    lib = OptionLibrary.open(path)
    metrics = fit_index(lib, "craftworld", **SMALL)
    yield lib, metrics
    lib.close()


def test_held_out_recall_and_set_size_small_budget(fitted):
    _, m = fitted
    for split in ("unseen_seeds", "unseen_combos"):
        assert m[split]["tasks"] >= 80
        assert m[split]["recall"] >= 0.95, (split, m[split])
        assert m[split]["set_ratio"] <= 1.6, (split, m[split])
    assert 0 < m["top_p"] <= 1


def test_index_is_stored_with_keys_net_and_run(fitted):
    lib, m = fitted
    refs, keys = lib.keys("craftworld")
    assert len(refs) == 15 and keys.shape == (15, 64)
    meta, weights = lib.load_index("craftworld")
    assert meta["env"] == "craftworld" and meta["run_id"] == m["run_id"]
    assert weights and all(np.isfinite(w).all() for w in weights.values())
    run = lib.get_run(m["run_id"])
    assert (
        run.kind == "index-fit"
        and run.metrics["unseen_seeds"]["recall"] == m["unseen_seeds"]["recall"]
    )
    idx = load_index(lib, "craftworld")
    assert sorted(idx.refs) == sorted(refs)
    assert idx.default_top_p == m["top_p"]


def test_retrieve_marks_needed_options_only_when_asked(fitted):
    lib, _ = fitted
    got = retrieve(lib, "craftworld", "bridge", seed=12345, needed=True)
    assert got and all(isinstance(r, Retrieved) for r in got)
    names = {r.name for r in got}
    assert {"get_wood", "get_iron", "use_workshop2"} <= names
    assert all(r.needed is not None for r in got)
    blind = retrieve(lib, "craftworld", "bridge", seed=12345)  # no oracle column: no planner
    assert [(r.ref, r.prob) for r in blind] == [(r.ref, r.prob) for r in got]
    assert all(r.needed is None for r in blind)
    assert [r.prob for r in got] == sorted((r.prob for r in got), reverse=True)
    assert got[0].ref == f"{got[0].name}@{got[0].version}"
    top2 = retrieve(lib, "craftworld", "bridge", seed=12345, top_k=2)
    assert len(top2) == 2
    everything = retrieve(lib, "craftworld", "bridge", seed=12345, threshold=0.0)
    assert len(everything) == 15
    # same seed, same answer
    assert retrieve(lib, "craftworld", "bridge", seed=12345, needed=True) == got
    # an observation given directly: needed is unknown
    from optlib.envs.catalog import family
    from optlib.retrieval import data as D

    api = family("craftworld")
    env = api.make_env("bridge")
    obs, _ = env.reset(seed=12345)
    state = api.state_descriptor(env)
    direct = retrieve(lib, "craftworld", "bridge", obs=obs, state=state)
    assert [r.ref for r in direct] == [r.ref for r in got]
    assert all(r.needed is None for r in direct)
    with pytest.raises(InvalidInputError, match="state"):  # the index reads the state too
        retrieve(lib, "craftworld", "bridge", obs=obs)
    # the varied instance of a seed (as the index's own instances): needed follows its world
    varied = retrieve(lib, "craftworld", "bridge", seed=12345, vary=True)
    ex = D.make_example(api, "bridge", 12345, vary=True)
    assert {r.name for r in varied if r.needed} <= ex.needed


def test_bad_input(fitted, tmp_path):
    lib, _ = fitted
    with pytest.raises(NotFoundError, match="kitchen"):
        retrieve(lib, "kitchen", "put_egg_on_plate-v000")  # no kitchen index yet
    with pytest.raises(NotFoundError, match="no_such_goal"):
        retrieve(lib, "craftworld", "no_such_goal")
    for p in (0.0, 1.01, -1.0):
        with pytest.raises(InvalidInputError, match="top-p"):
            retrieve(lib, "craftworld", "bridge", top_p=p)
    with pytest.raises(NotFoundError, match="unknown env"):
        retrieve(lib, "minecraft", "bridge")
    with pytest.raises(InvalidInputError):
        fit_index(lib, "craftworld", tasks=0)
    # keys without a query network (set by hand) are not an index yet
    other = OptionLibrary.open(tmp_path / "keys-only.db")
    from optlib.envs.builtins import builtin_specs
    from optlib.library import register_options

    register_options(other, builtin_specs())
    other.set_keys("craftworld", {"get_wood@1": np.ones(64, np.float32)})
    with pytest.raises(NotFoundError, match="query network"):
        retrieve(other, "craftworld", "plank")


def test_fit_option_key_keeps_old_retrieval(fitted):
    lib, _ = fitted
    rec = lib.add("plank_maker", env="craftworld", kind="neural", description="test option")
    examples = [("plank", s) for s in range(2000, 2030)]
    m = fit_option_key(lib, "craftworld", rec.ref, examples, rehearse=300, eval_tasks=100)
    assert m["positives"] == 30
    assert m["new_recall"] >= 0.9
    assert m["new_false_positive"] <= 0.4  # a small-budget index; see docs for the full one
    assert m["old_recall_after"] >= m["old_recall_before"] - 0.02
    idx = load_index(lib, "craftworld")
    assert rec.ref in idx.refs and idx.keys.shape == (16, 64)
    got = retrieve(lib, "craftworld", "plank", seed=4242)
    assert rec.ref in {r.ref for r in got}
    assert lib.get_run(m["run_id"]).kind == "index-add-key"
    assert {(u.task, u.seed) for u in usage_labels(lib, "craftworld") if rec.ref in u.refs} == set(
        examples
    )
    with pytest.raises(InvalidInputError, match="used"):
        fit_option_key(lib, "craftworld", rec.ref, [("plank", 1, False)])
    with pytest.raises(NotFoundError):
        fit_option_key(lib, "nope", rec.ref, examples)


def test_labelled_rehearsal_replaces_assumed_negatives(fitted):
    """An option doing a common step (here: whatever get_wood does, labelled by the planner's
    recipes): rehearsed instances assumed negative hide its use on other tasks; labelled, its
    key generalises to a task none of its examples has (stick)."""
    from optlib.envs.catalog import family
    from optlib.retrieval import data as D

    lib, _ = fitted
    api = family("craftworld")
    pairs = rehearsal_pairs(lib, "craftworld", 300)
    assert len(pairs) == 300 and len(set(pairs)) == 300
    first = D.split_pairs(api, n_train=SMALL["tasks"], n_eval=1, seed=0)["train"][:300]
    assert pairs == first  # the index's own training instances (its stored budget and seed)
    labelled = [
        (t, s, "get_wood" in ex.plans[0])
        for t, s in pairs
        if t != "stick" and (ex := D.make_example(api, t, s)).plans
    ]
    plank = [("plank", s) for s in range(2000, 2030)]

    def stick_affinity(ref: str) -> float:
        idx = load_index(lib, "craftworld")
        j = idx.refs.index(ref)
        exs = [D.make_example(api, "stick", 4000 + i) for i in range(10)]
        return float(np.mean([idx.affinities(e.obs, e.goal, e.state)[j] for e in exs]))

    assumed = lib.add("wood_user", env="craftworld", kind="neural", description="test option")
    m_a = fit_option_key(lib, "craftworld", assumed.ref, plank, rehearse=300, eval_tasks=60)
    known = lib.add("wood_user2", env="craftworld", kind="neural", description="test option")
    # (plank, 2000) given again as unused: still a positive (any use counts)
    examples = [*labelled, *plank, ("plank", 2000, False)]
    m_l = fit_option_key(
        lib, "craftworld", known.ref, examples, rehearse=0, eval_tasks=60, top_p=0.9
    )
    assert m_l["rehearsal"] == 0 and m_a["rehearsal"] == 300
    assert m_l["positives"] == sum(u for *_, u in labelled) + len(plank)
    assert m_l["top_p"] == 0.9 and m_a["top_p"] == load_index(lib, "craftworld").default_top_p
    for k in ("new_affinity_train", "new_affinity_fresh", "new_affinity_other"):
        assert 0.0 <= m_l[k] <= 1.0
    a_assumed, a_known = stick_affinity(assumed.ref), stick_affinity(known.ref)
    assert a_known >= 0.5 and a_known >= a_assumed + 0.3, (a_assumed, a_known)


def test_usage_labels_round_trip(tmp_path):
    lib = OptionLibrary.open(tmp_path / "u.db")
    from optlib.envs.builtins import builtin_specs
    from optlib.library import register_options

    register_options(lib, builtin_specs())
    labels = [UsageLabel("plank", 3, ["get_wood@1", "use_workshop0"])]
    add_usage_labels(lib, "craftworld", labels)
    got = usage_labels(lib, "craftworld")
    assert got == [UsageLabel("plank", 3, ["get_wood@1", "use_workshop0@1"])]
    with pytest.raises(NotFoundError):
        add_usage_labels(lib, "craftworld", [UsageLabel("plank", 3, ["no_such@1"])])
    with pytest.raises(NotFoundError):
        add_usage_labels(lib, "craftworld", [UsageLabel("no_task", 3, ["get_wood@1"])])
    m = fit_index(lib, "craftworld", tasks=60, epochs=1, eval_tasks=30)
    assert lib.get_run(m["run_id"]).config["usage_labels"] == 1


def test_same_seed_same_index(tmp_path):
    outs = []
    for i in range(2):
        lib = OptionLibrary.open(tmp_path / f"s{i}.db")
        fit_index(lib, "craftworld", tasks=60, epochs=2, eval_tasks=30, seed=5)
        outs.append(lib.keys("craftworld"))
        lib.close()
    assert outs[0][0] == outs[1][0]
    assert np.array_equal(outs[0][1], outs[1][1])


def test_a_refit_at_another_dim_replaces_the_index(tmp_path):
    # before: refused, the first fit's keys pinned the dim for good
    with OptionLibrary.open(tmp_path / "lib.db") as lib:
        fit_index(lib, "craftworld", tasks=60, epochs=2, eval_tasks=5, seed=5)
        fit_index(lib, "craftworld", tasks=60, epochs=2, eval_tasks=5, seed=5, dim=32)
        refs, keys = lib.keys("craftworld")
        assert keys.shape == (15, 32) and lib.load_index("craftworld")[0]["dim"] == 32
        assert retrieve(lib, "craftworld", "plank", seed=1)  # the new index answers


def test_kitchen_small_budget(tmp_path):
    """The thesis's six kitchen tasks (Table 5) on unseen kitchens, over all 42 options."""
    from optlib.envs.catalog import family

    six = family("kitchen").task_names()[:6]
    assert "put_egg_on_plate-v000" in six
    lib = OptionLibrary.open(tmp_path / "k.db")
    m = fit_index(
        lib, "kitchen", tasks=150, epochs=30, eval_tasks=40, task_names=six, hidden=(256, 256)
    )
    assert m["options"] == 42 and "unseen_tasks" not in m
    for split in ("unseen_seeds", "unseen_combos"):
        assert m[split]["recall"] >= 0.95, (split, m[split])
        assert m[split]["set_ratio"] <= 1.5, (split, m[split])
    got = retrieve(lib, "kitchen", "put_egg_on_plate-v000", seed=77)
    assert {"pickup_egg", "puton_plate"} <= {r.name for r in got}


@pytest.fixture(scope="module")
def gapped(tmp_path_factory):
    """An index fitted as a stream fits it when ``use_workshop0`` is removed."""
    lib = OptionLibrary.open(tmp_path_factory.mktemp("gap") / "lib.db")
    metrics = fit_index(lib, "craftworld", exclude=["use_workshop0"], **SMALL)
    yield lib, metrics
    lib.close()


def test_gap_key_marks_what_the_library_cannot_solve(gapped, fitted):
    from optlib.envs.catalog import family
    from optlib.retrieval import data as D
    from optlib.retrieval.fitting import gap_labels

    lib, m = gapped
    idx = load_index(lib, "craftworld")
    assert "use_workshop0" not in idx.names and idx.config["excluded"] == ["use_workshop0"]
    # the labels: no plan within the index's options (plank needs use_workshop0, bridge not)
    api = family("craftworld")
    plank, bridge = D.make_example(api, "plank", 3), D.make_example(api, "bridge", 3)
    assert gap_labels([plank, bridge], idx.names).tolist() == [1.0, 0.0]
    assert gap_labels([plank], [*idx.names, "use_workshop0"]).tolist() == [0.0]
    g = m["gap"]
    assert g["fitted"] and 0.1 < g["train_share"] < 0.5
    assert g["affinity_gap"] >= g["affinity_solved"] + 0.3, g
    # a library that solves everything has no gap to learn
    assert fitted[0].load_index("craftworld")[0]["config"]["gap_key"] is None
    assert fitted[1]["gap"] == {"train_share": 0.0, "fitted": False}


def test_gap_prior_sends_a_new_key_where_the_library_lacks(gapped):
    """A key fitted on plank's instances only: with the gap prior it is retrieved for hammer
    (it needs what the library lacks too, no label says so) and not for bridge (solvable);
    without it, the rehearsed instances of other tasks are its negatives."""
    from optlib.envs.catalog import family
    from optlib.retrieval import data as D

    lib, _ = gapped
    plank = [("plank", s) for s in range(2000, 2030)]
    plain = lib.add("plank_plain", env="craftworld", kind="neural", description="test option")
    m0 = fit_option_key(lib, "craftworld", plain.ref, plank, eval_tasks=60)  # prior "none"
    assert not m0["gap_prior"] and m0["new_hit_gap"] <= 0.5, m0  # rehearsed as negatives
    rec = lib.add("plank_maker", env="craftworld", kind="neural", description="test option")
    m = fit_option_key(lib, "craftworld", rec.ref, plank, eval_tasks=60, prior="gap")
    assert m["gap_prior"] and m["new_recall"] >= 0.9
    assert m["new_hit_gap"] >= 0.8 and m["new_hit_solved"] <= 0.2, m
    with pytest.raises(InvalidInputError, match="prior must be one of none, gap"):
        fit_option_key(lib, "craftworld", rec.ref, plank, prior="base")
    api, idx = family("craftworld"), load_index(lib, "craftworld")
    j = idx.refs.index(rec.ref)

    def affinity(task: str) -> float:
        exs = [D.make_example(api, task, 5000 + i) for i in range(10)]
        return float(np.mean([idx.affinities(e.obs, e.goal, e.state)[j] for e in exs]))

    assert affinity("hammer") >= 0.5 and affinity("bridge") <= 0.2
    got = retrieve(lib, "craftworld", "hammer", seed=4243)
    assert rec.ref in {r.ref for r in got}


def test_a_retired_option_is_never_offered_nor_fitted(tmp_path):
    with OptionLibrary.open(tmp_path / "lib.db") as lib:
        fit_index(lib, "craftworld", tasks=60, epochs=2, eval_tasks=5, seed=5)
        before = retrieve(lib, "craftworld", "bridge", seed=3, top_p=1.0)
        assert "get_iron@1" in [r.ref for r in before]
        lib.retire("get_iron", reason="test")
        idx = load_index(lib, "craftworld")
        assert "get_iron@1" not in idx.refs and len(idx.refs) == 14
        after = retrieve(lib, "craftworld", "bridge", seed=3, top_p=1.0)
        assert "get_iron@1" not in [r.ref for r in after]
        kept = {r.ref: r.prob for r in before if r.ref != "get_iron@1"}
        assert {r.ref: r.prob for r in after} == pytest.approx(kept)  # the others as before
        fit_index(lib, "craftworld", tasks=60, epochs=2, eval_tasks=5, seed=5)  # a refit
        assert "get_iron@1" not in lib.keys("craftworld")[0]
        lib.unretire("get_iron")
        assert "get_iron@1" not in load_index(lib, "craftworld").refs  # until the next fit
        for ref in load_index(lib, "craftworld").refs:
            lib.retire(ref)
        with pytest.raises(NotFoundError, match="every option of index 'craftworld' is retired"):
            load_index(lib, "craftworld")
