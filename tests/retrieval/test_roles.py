"""One option per role: grouping by coinciding affinities, choosing by recorded success, and
retrieve / select / fit_option_key on a real library and a real (small) CraftWorld index."""

from __future__ import annotations

import numpy as np
import pytest

from optlib.core.errors import InvalidInputError
from optlib.envs.catalog import family
from optlib.library import OptionLibrary
from optlib.retrieval import data as D
from optlib.retrieval.index import fit_index, load_index, retrieve
from optlib.retrieval.keys import fit_option_key, rehearsal_pairs
from optlib.retrieval.roles import RoleTable, coinciding_role, correlations
from optlib.retrieval.topp import sigmoid


# -- the pieces ---------------------------------------------------------------------------------
def test_role_table_groups_and_picks_by_success_then_logit():
    rt = RoleTable.build(["a", "b", "a", "c", "a"], [0.9, None, 0.95, None, None])
    assert rt.grouped and list(rt.names) == ["a", "b", "c"]
    assert rt.members(0).tolist() == [0, 2, 4]
    logits = np.array([5.0, 1.0, 3.0, -2.0, 9.0], np.float32)
    # a role's logit is that of the option answering it: the best success's, not the highest
    assert rt.role_logits(logits).tolist() == [3.0, 1.0, -2.0]
    allowed = np.array([True, True, False, True, True])
    assert rt.role_logits(logits, allowed).tolist() == [5.0, 1.0, -2.0]
    assert rt.role_logits(logits, np.array([False, True, False, True, False]))[0] == -np.inf
    m = rt.members(0)
    assert rt.pick(m, logits[m]) == 2  # best recorded success, though 4 has the top logit
    assert rt.pick(np.array([4]), logits[[4]]) == 4
    rt2 = RoleTable.build(["x", "x", "x"], [None, None, 0.5])
    assert rt2.pick(np.array([0, 1]), np.array([1.0, 2.0])) == 1  # unknown: by logit
    assert rt2.pick(np.array([0, 1, 2]), np.array([1.0, 2.0, -5.0])) == 2  # known beats unknown
    assert rt2.pick(np.array([0, 1]), np.array([2.0, 2.0])) == 0  # ties: index order
    assert not RoleTable.build(["a", "b"], [None, None]).grouped


def _setup(seed: int = 0):
    rng = np.random.default_rng(seed)
    q = rng.standard_normal((400, 8)).astype(np.float32) * 3
    keys = rng.standard_normal((4, 8)).astype(np.float32)
    return rng, q, keys


def test_coinciding_role_copy_new_never_ambiguous_veto():
    rng, q, keys = _setup()
    refs = ["a@1", "b@1", "c@1", "d@1"]
    roles = ["a", "b", "c", "d"]
    copy = keys[1] * 0.7 + rng.standard_normal(8).astype(np.float32) * 0.05
    got = coinciding_role(keys, refs, roles, q, copy)
    assert got["role"] == "b" and got["with"] == "b@1" and got["agreement"] >= 0.9
    assert got["runner_up"]["agreement"] < 0.9 and got["instances"] == 400
    # a new direction: a role of its own
    other = rng.standard_normal(8).astype(np.float32)
    got = coinciding_role(keys, refs, roles, q, other)
    assert got["role"] is None and got["reason"] == "coincides with no role"
    # never retrieved: not grouped, whatever it correlates with
    q2 = q.copy()
    q2[:, 0] = 10.0 + np.abs(q[:, 0])
    faint = keys[1] * 0.001
    faint[0] = -1.0  # logits <= -10 on every query
    got = coinciding_role(keys, refs, roles, q2, faint)
    assert got["role"] is None and "never retrieved" in got["reason"]
    # two roles with the same affinities (always needed together): ambiguous
    twin = np.concatenate([keys, keys[1:2]])
    got = coinciding_role(twin, [*refs, "e@1"], [*roles, "e"], q, copy)
    assert got["role"] is None and got["reason"].startswith("ambiguous")
    # ... but two options of one role are not two roles
    got = coinciding_role(twin, [*refs, "b2@1"], [*roles, "b"], q, copy)
    assert got["role"] == "b"
    # recorded behaviour that contradicts the match vetoes it; agreeing behaviour does not
    veto = [{"ref": "b@1", "name": "b", "agreement": 0.1, "n": 12}]
    assert coinciding_role(keys, refs, roles, q, copy, closest=veto)["role"] is None
    ok = [{"ref": "b@1", "name": "b", "agreement": 0.8, "n": 12}]
    assert coinciding_role(keys, refs, roles, q, copy, closest=ok)["role"] == "b"
    assert coinciding_role(keys[:0], [], [], q, copy)["role"] is None


def test_correlations_match_numpy_and_handle_flat_keys():
    rng, q, keys = _setup(1)
    keys[2] = 0.0  # affinity 0.5 everywhere: no variation, correlation 0
    new = sigmoid(q @ keys[0])
    r = correlations(keys, q, new)
    ref = [np.corrcoef(sigmoid(q @ k).astype(np.float64), new)[0, 1] for k in keys[[0, 1, 3]]]
    assert r[[0, 1, 3]] == pytest.approx(ref, abs=1e-6) and r[2] == 0.0
    assert correlations(keys, q, np.full(len(q), 0.3)).tolist() == [0.0] * 4


# -- on a real index ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    path = tmp_path_factory.mktemp("roles") / "lib.db"
    lib = OptionLibrary.open(path)
    fit_index(lib, "craftworld", tasks=500, epochs=15, eval_tasks=40, seed=0, hidden=(128, 128))
    yield lib
    lib.close()


def _copy(lib, name: str, of: str, *, noise: float = 0.0, success: float | None = None):
    """Add option ``name`` whose key in the index is ``of``'s (plus noise)."""
    if not lib.exists(name):
        lib.add(name, env="craftworld", kind="neural", tags=["learned"])
    refs, keys = lib.keys("craftworld")
    k = keys[refs.index(lib.get(of).ref)].copy()
    k += np.random.default_rng(len(name)).standard_normal(k.shape).astype(np.float32) * noise
    lib.set_keys("craftworld", {name: k})
    if success is not None:
        lib.record_evaluation(name, success)
    return lib.get(name).ref


def _bridge_needs_wood(lib) -> int:
    for s in range(50):
        if "get_wood" in {r.name for r in retrieve(lib, "craftworld", "bridge", seed=s)}:
            return s
    raise AssertionError("no bridge world retrieves get_wood")


def test_retrieve_returns_one_option_per_role_the_most_reliable(lib):
    seed = _bridge_needs_wood(lib)
    before = retrieve(lib, "craftworld", "bridge", seed=seed)
    assert all(r.members == 1 and r.role == r.name for r in before)
    a = _copy(lib, "wood_twin_a", "get_wood", success=0.97)
    b = _copy(lib, "wood_twin_b", "get_wood", noise=0.01, success=0.5)
    try:
        # not grouped yet: every copy comes back
        flat = [r.ref for r in retrieve(lib, "craftworld", "bridge", seed=seed)]
        assert a in flat and b in flat and "get_wood@1" in flat
        lib.set_role(a, "get_wood", source="keys")
        lib.set_role(b, "get_wood", source="keys")
        got = retrieve(lib, "craftworld", "bridge", seed=seed, needed=True)
        wood = [r for r in got if r.role == "get_wood"]
        assert [r.ref for r in wood] == [a]  # success 0.97 beats unknown and 0.5
        assert wood[0].members == 3 and wood[0].success == 0.97 and wood[0].needed is True
        assert wood[0].prob > 0
        assert [r.ref for r in got if r.role != "get_wood"] == [
            r.ref for r in before if r.name != "get_wood"
        ]
        # every option again without dedupe, the same options as before grouping
        assert {r.ref for r in retrieve(lib, "craftworld", "bridge", seed=seed, dedupe=False)} == (
            set(flat)
        )
        # an excluded option's role is answered by its next best option
        ex = retrieve(lib, "craftworld", "bridge", seed=seed, exclude=["wood_twin_a"])
        assert [r.ref for r in ex if r.role == "get_wood"] == [b]
        ex = retrieve(lib, "craftworld", "bridge", seed=seed, exclude=[a, b, "get_wood"])
        assert not [r for r in ex if r.role == "get_wood"]
        # top-k counts roles, not options
        k = retrieve(lib, "craftworld", "bridge", seed=seed, top_k=len(before))
        assert len(k) == len(before) and len({r.role for r in k}) == len(k)
        with pytest.raises(InvalidInputError, match="list"):
            retrieve(lib, "craftworld", "bridge", seed=seed, exclude="get_wood")
        # same library, same query: same answer
        assert retrieve(lib, "craftworld", "bridge", seed=seed, needed=True) == got
    finally:
        lib.delete_keys("craftworld", [a, b])
        lib.clear_role(a)
        lib.clear_role(b)


def test_int8_backend_answers_the_same_roles(lib):
    pytest.importorskip("numkong")
    a = _copy(lib, "wood_twin_a", "get_wood", success=0.97)
    lib.set_role(a, "get_wood", source="keys")
    try:
        api = family("craftworld")
        ex = D.make_example(api, "bridge", 3)
        f32 = load_index(lib, "craftworld").select(ex.obs, ex.goal, state=ex.state)
        i8 = load_index(lib, "craftworld", backend="int8").select(ex.obs, ex.goal, state=ex.state)
        assert [r.ref for r in f32] == [r.ref for r in i8]
        assert [r.prob for r in f32] == pytest.approx([r.prob for r in i8], abs=1e-6)
    finally:
        lib.delete_keys("craftworld", [a])
        lib.clear_role(a)


def test_fit_option_key_records_the_role_it_finds(lib):
    api = family("craftworld")
    pairs = rehearsal_pairs(lib, "craftworld", 300)
    # a learned option used wherever get_wood is needed (labelled by the planner on the
    # default worlds, as a caller labels by behaviour): it does what get_wood does
    exs = D.collect(api, pairs)
    labels = [(e.task, e.seed, "get_wood" in e.needed) for e in exs]
    lib.add("chopper", env="craftworld", kind="neural", tags=["learned"])
    m = fit_option_key(lib, "craftworld", "chopper", labels, rehearse=0, eval_tasks=40, epochs=300)
    assert m["role"]["role"] == "get_wood" and m["role"]["recorded"] is True, m["role"]
    rec = lib.role_records(["chopper"])["chopper@1"]
    assert rec["source"] == "keys" and rec["evidence"]["index"] == "craftworld"
    assert rec["evidence"]["with"] == "get_wood@1" and rec["evidence"]["agreement"] >= 0.9
    # a plank-only option does something no option does: a role of its own
    lib.add("planker", env="craftworld", kind="neural", tags=["learned"])
    m = fit_option_key(
        lib,
        "craftworld",
        "planker",
        [("plank", s) for s in range(2000, 2020)],
        rehearse=300,
        eval_tasks=40,
        epochs=300,
    )
    assert m["role"]["role"] is None and m["role"]["recorded"] is False
    assert lib.roles(["planker"]) == {"planker@1": "planker"}
    # a declared role stands
    lib.set_role("chopper", "chopping")
    m = fit_option_key(lib, "craftworld", "chopper", labels, rehearse=0, eval_tasks=40, epochs=300)
    assert m["role"]["recorded"] is False and lib.roles(["chopper"]) == {"chopper@1": "chopping"}
