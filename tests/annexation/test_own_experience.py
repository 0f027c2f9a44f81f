"""The loop learns from the agent's own experience: nothing in annexation or a stream reads the
planner or builds an option the stream removed.

The family's ``plan`` and its ``make_option`` for the removed option are replaced by functions
that raise whenever the loop calls them. The callers let through, by name: the imitation tool
(``optlib.annexation.imitation``, the named demonstrator of the first task's skill: what it
imitates is the removed option, and its lineage says so), the catalogue's listing of the
family's option records (``optlib.envs.builtins``, from which the stream drops the removed one
before anything sees it) and - for the planner only - the fitting of the retrieval index
(``optlib.retrieval.index.fit_index``, whose training labels are the planner's recipes: the
one allowed exception) and of a new option's key (``retrieval.keys._index_instances``: its
rehearsal of the index's own training instances and its held-out figures; the new key's own
examples and labels come from annex, and no planner filters them). Retrieval at run time is not let through: a stream's index retrieval queries the index
with what the agent sees and asks no planner. Annex - its start states, its reliability gate,
its temperature, its distillation and its key's labels - and each task's retrieval, training,
baseline and retention then run on the CraftWorld and Kitchen streams, and the annexed option is
found and used; a stream with the default retrieval and every task learnt by RL completes too.
"""

from __future__ import annotations

import sys

import pytest

from optlib.envs.catalog import family
from optlib.library.store import OptionLibrary
from optlib.streams import run_stream

ALLOWED = ("optlib.annexation.imitation", "optlib.envs.builtins")
INDEX_FITS = {
    ("optlib.retrieval.index", "fit_index"),
    ("optlib.retrieval.keys", "_index_instances"),
}
"""Where the planner may be read: the index's training labels, and a key fit's rehearsal and
held-out instances (before: the whole key fit, whose own examples were filtered by it)."""
LOOP = ("optlib.annexation.", "optlib.streams.", "optlib.adaptation.", "optlib.retrieval.")


class Forbidden(AssertionError):
    """The loop reached for knowledge that a real agent would not have."""


def _callers() -> list[tuple[str, str]]:
    f, frames = sys._getframe(2), []
    while f is not None:
        frames.append((str(f.f_globals.get("__name__", "")), f.f_code.co_name))
        f = f.f_back
    return frames


def _guard(what: str, *, allow_index_fit: bool) -> None:
    frames = _callers()
    if any(m.startswith(ALLOWED) for m, _ in frames):
        return
    if allow_index_fit and any(fr in INDEX_FITS for fr in frames):
        return
    if any(m.startswith(LOOP) for m, _ in frames):
        where = [f"{m}.{fn}" for m, fn in frames if m.startswith("optlib")]
        raise Forbidden(f"{what} called from {where}")


@pytest.fixture
def blind(monkeypatch):
    """Make ``env``'s planner and its removed option impossible to use from the loop."""
    calls: list[str] = []

    def patch(env: str, removed: str) -> list[str]:
        api = family(env)
        plan, make_option = api.plan, api.make_option

        def guarded_plan(task, state):
            _guard(f"{env}.plan({task!r})", allow_index_fit=True)
            calls.append("plan")
            return plan(task, state)

        def guarded_make_option(name, *a, **kw):
            if name == removed:
                _guard(f"{env}.make_option({name!r})", allow_index_fit=False)
                calls.append(name)
            return make_option(name, *a, **kw)

        monkeypatch.setattr(api, "plan", guarded_plan)
        monkeypatch.setattr(api, "make_option", guarded_make_option)
        return calls

    return patch


def _check(doc, lib_path, annexed_name_part: str) -> None:
    first, second = doc["results"][0]["tasks"]
    assert first["annex"]["status"] == "annexed", first["annex"]
    (opt,) = first["annex"]["options"]
    assert annexed_name_part in opt["effect"]
    assert opt["success_training_starts"] >= 0.5
    key = opt["key"]
    assert key["fitted"], key
    assert key["usage"]["rule"] == "appears in the agent's successful recorded episodes"
    assert key["usage"]["positives"] > 0
    assert second["annexed_offered"] == [opt["name"]]
    assert opt["name"] in second["options"]
    assert second["baseline"]["options"] == [n for n in second["options"] if n != opt["name"]]
    # its key refitted after the second task, over both tasks' successful episodes
    refit = second["key_refits"][opt["name"]]
    if refit["fitted"]:
        assert set(refit["tasks"]) <= {first["task"], second["task"]}
        assert refit["positives"] > 0
    else:
        assert "no successful recorded episode" in refit["reason"]
    rf = second["retrieval_final"]
    assert set(rf) == {"retrieved_before", "retrieved_now", "lost", "new_unused"}
    assert second["retention"] is None or 0.0 <= second["retention"] <= 2.0
    with OptionLibrary.open(lib_path, readonly=True) as lib:
        lin = lib.lineage(opt["ref"])["lineage"]
        assert lin["start_source"] == "recorded handovers"
        assert lin["learner"].startswith("imitation of ")


CRAFT = """
name = "blind-craftworld"
env = "craftworld"
remove = ["use_workshop0"]

[defaults]
retrieval = "index"
steps = 1500
eval_episodes = 10
window = 500
log_every = 500
num_envs = 4

[index]
tasks = 120
epochs = 4
eval_tasks = 40

[[task]]
task = "plank"
learner = "imitation"

[[task]]
task = "hammer"
"""


def test_craftworld_stream_without_planner_or_removed_option(tmp_path, blind):
    calls = blind("craftworld", "use_workshop0")
    f = tmp_path / "s.toml"
    f.write_text(CRAFT)
    doc = run_stream(f, db=tmp_path / "lib.db", seeds=1, out=tmp_path / "out")
    _check(doc, tmp_path / "lib.db", "inventory.plank 0->1")
    assert "use_workshop0" in calls  # the imitation tool did build it: the guard was live


KITCHEN = """
name = "blind-kitchen"
env = "kitchen"
remove = ["puton_countertop"]

[defaults]
retrieval = "index"
abstraction = "held-object"
steps = 1000
eval_episodes = 6
window = 500
log_every = 500
num_envs = 3

[index]
tasks = 100
epochs = 3
eval_tasks = 30

[[task]]
task = "put_crockery_bottle_on_table_countertop-v000"
learner = "imitation"

[[task]]
task = "serve_beverage_coffee_on_table_countertop-v002"
"""


@pytest.mark.slow(seconds=20)
def test_kitchen_stream_without_planner_or_removed_option(tmp_path, blind):
    calls = blind("kitchen", "puton_countertop")
    f = tmp_path / "s.toml"
    f.write_text(KITCHEN)
    doc = run_stream(f, db=tmp_path / "lib.db", seeds=1, out=tmp_path / "out")
    _check(doc, tmp_path / "lib.db", "held.in.CounterTop 0->1")
    assert "puton_countertop" in calls


RL = """
name = "blind-rl"
env = "craftworld"
remove = ["use_workshop0"]

[defaults]
steps = 1500
eval_episodes = 10
window = 500
log_every = 500
num_envs = 4

[index]
tasks = 120
epochs = 4
eval_tasks = 40

[[task]]
task = "plank"

[[task]]
task = "hammer"
"""


def test_a_stream_with_the_default_retrieval_reads_no_planner(tmp_path, blind):
    """No ``retrieval`` key, every task learnt by RL: each task retrieves through the index
    (fitted first, on the planner's labels: the allowed exception) and the stream completes -
    retrieval, training, annex (here refused: 1500 steps teach no crafting), the baseline-free
    second task and the retention pass with the final library re-retrieved."""
    calls = blind("craftworld", "use_workshop0")
    f = tmp_path / "s.toml"
    f.write_text(RL)
    doc = run_stream(f, db=tmp_path / "lib.db", seeds=1, out=tmp_path / "out")
    rows = doc["results"][0]["tasks"]
    assert [r["task"] for r in rows] == ["plank", "hammer"]
    for r in rows:
        assert r["retrieval"]["mode"] == "index" and r["retrieval"]["oracle"] is False
        assert "use_workshop0" not in r["options"]
        assert r["annex"]["status"] in ("annexed", "refused", "skipped")
        assert set(r["retrieval_final"]) >= {"retrieved_before", "retrieved_now"}
    assert [r["retrieval"] for r in doc["summary"]] == ["index", "index"]
    assert "plan" in calls  # the index fit read its labels: the guard was live


def test_the_guard_bites(blind, tmp_path):
    """The guard raises for the loop's own calls (so the tests above would catch a leak): the
    oracles of annexation and of a stream's retrieval, and the index's retrieval when asked for
    its oracle column (the planner's needed options); without it, and in ``optlib.train``'s
    retrieval, no planner is asked (before: every retrieval without an observation asked it)."""
    import optlib
    from optlib.annexation.starts import oracle_start_states
    from optlib.library.store import OptionLibrary
    from optlib.retrieval.index import fit_index, retrieve
    from optlib.streams.retrieve import _recipe_options, index_retrieve

    blind("craftworld", "use_workshop0")
    with pytest.raises(Forbidden, match="plan"):
        oracle_start_states("craftworld", "plank", ["get_wood"], worlds=1, seed=0)
    with pytest.raises(Forbidden, match="plan"):
        _recipe_options("craftworld", "plank", 0)
    with OptionLibrary.open(tmp_path / "lib.db", create=True) as lib:
        from optlib.streams import prepare_library

        prepare_library(lib, "craftworld", ["use_workshop0"])
        fit_index(lib, "craftworld", tasks=30, epochs=1, eval_tasks=5)  # allowed: the labels
        with pytest.raises(Forbidden, match="plan"):
            retrieve(lib, "craftworld", "plank", needed=True)
        got = retrieve(lib, "craftworld", "plank")
        assert got and all(r.needed is None for r in got)
        assert index_retrieve(lib, "craftworld", "plank", 0, 0.9)  # what a stream calls
    run = optlib.train(tmp_path / "lib.db", "craftworld", "plank", retrieve=True, steps=200)
    assert run["retrieved"] and run["seeds"][0]["eval_success_rate"] is not None
