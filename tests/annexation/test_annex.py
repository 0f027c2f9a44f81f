"""``annex``: packaging a run's base network as library options (duplicates, split, CLI)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from optlib.adaptation.neural_option import NeuralOption, load_option
from optlib.annexation.annex import AnnexSettings, annex
from optlib.annexation.errors import AnnexError, DuplicateOptionError
from optlib.cli.main import main
from optlib.library.store import OptionLibrary
from optlib.streams import prepare_library


def test_annex_adds_a_neural_option_with_lineage_and_evaluation(plank_lib):
    lib, run = plank_lib
    before = len(lib.find(env="craftworld"))
    rep = annex(lib, run)
    (o,) = rep["options"]
    assert o["ref"] == "make_plank@1"
    assert o["effect"] == "inventory.wood 1->0, inventory.plank 0->1"
    assert o["success_training_starts"] >= 0.5
    assert 0.0 <= o["success_random_starts"] <= 1.0
    assert len(lib.find(env="craftworld")) == before + 1
    rec = lib.get("make_plank")
    assert rec.kind == "neural" and "annexed" in rec.tags
    assert rec.metadata["evaluation"]["training_starts"]["n"] > 0
    lin = lib.lineage("make_plank")
    assert json.dumps(lin).count("get_wood") >= 1  # trained beside get_wood
    assert lin["lineage"]["learner"].startswith("imitation of use_workshop0 (DAgger")
    assert lin["lineage"]["start_source"] == "recorded handovers"
    assert "missing" not in lin["lineage"]  # the recipe's missing step is not annex's to know
    assert lib.runs(kind="annex")[-1].metrics["options"] == ["make_plank@1"]
    opt = load_option(lib, "make_plank")
    assert isinstance(opt, NeuralOption) and opt.max_steps == o["max_steps"]


def test_near_duplicate_is_refused_then_forced_as_new_version(
    tmp_path, capsys, plank_actor, imitation
):
    # This library still holds the pre-encoded use_workshop0: the packaged option repeats it.
    lib = OptionLibrary.open(tmp_path / "dup.db")
    prepare_library(lib, "craftworld", [])
    segs = imitation.demonstration(plank_actor, "plank", ["get_wood"])[0]
    run = _add_run(lib, plank_actor, segs)
    n = len(lib.find(env="craftworld", all_versions=True))
    with pytest.raises(DuplicateOptionError, match="use_workshop0@1"):
        annex(lib, run)
    assert len(lib.find(env="craftworld", all_versions=True)) == n  # nothing written
    rep = annex(lib, run, force=True)
    assert rep["options"][0]["ref"] == "use_workshop0@2"
    assert rep["options"][0]["duplicate_of"] == "use_workshop0@1"
    assert lib.get("use_workshop0").kind == "neural"
    assert lib.get("use_workshop0@1").kind == "scripted"
    # its lineage names the version it supersedes (which is not its parent) ...
    assert lib.lineage("use_workshop0@2")["lineage"]["replaces"] == "use_workshop0@1"
    # a name given with force wins (before: it landed as use_workshop0@3 all the same)
    rep = annex(lib, run, force=True, name="my_workshop")
    assert rep["options"][0]["ref"] == "my_workshop@1"
    assert rep["options"][0]["duplicate_of"] == "use_workshop0@2"  # the same run's, by provenance
    assert lib.get("use_workshop0").ref == "use_workshop0@2"  # untouched
    assert lib.lineage("my_workshop")["lineage"]["replaces"] is None
    lib.close()
    # ... and `optlib lineage` says so
    capsys.readouterr()
    assert main(["lineage", "use_workshop0", "--db", str(tmp_path / "dup.db")]) == 0
    out = capsys.readouterr().out
    assert "replaces use_workshop0@1" in out.splitlines()[-1], out


def test_a_near_duplicate_subtask_is_skipped_and_the_others_annexed(tmp_path, imitation):
    # bridge beside get_iron in a library that still holds get_wood: of the base network's two
    # subtasks, fetching the wood repeats get_wood (on 82 % of its start states: the bar is
    # lowered to 80 % for this weak imitation) and crafting the bridge is new.
    lib = OptionLibrary.open(tmp_path / "skip.db")
    prepare_library(lib, "craftworld", ["use_workshop2"])
    run = imitation.add_run(lib, "bridge", ["get_iron"], episodes=80)
    st = AnnexSettings(min_success=0.25, duplicate_threshold=0.8)
    n = len(lib.find(env="craftworld", all_versions=True))
    with pytest.raises(DuplicateOptionError, match="get_wood@1"):
        annex(lib, run, settings=st)  # the CLI's rule: the whole run is refused
    assert len(lib.find(env="craftworld", all_versions=True)) == n
    rep = annex(
        lib, run, name="bridge_skill", settings=st, skip_duplicates=True, hidden=["use_workshop2"]
    )
    # of the two numbered subtasks one lands: it takes the bare name
    assert [o["name"] for o in rep["options"]] == ["bridge_skill"]
    assert rep["options"][0]["effect"].endswith("inventory.bridge 0->1")
    (left,) = [m for m in rep["skipped"] if "near-duplicate" in m]
    assert "get_wood@1" in left and "not annexed" in left and "bridge_skill_1" in left
    assert len(lib.find(env="craftworld", all_versions=True)) == n + 1
    assert lib.get("get_wood").kind == "scripted"  # untouched
    lib.close()


def test_two_missing_options_are_split(tmp_path, imitation):
    # bridge = wood + iron at workshop2, trained beside get_iron only: the base network both
    # fetches the wood and crafts the bridge, two subtasks in two separate segments.
    lib = OptionLibrary.open(tmp_path / "split.db")
    prepare_library(lib, "craftworld", ["get_wood", "use_workshop2"])
    run = imitation.add_run(lib, "bridge", ["get_iron"], episodes=80)
    # the imitation policy is weaker at two subtasks than at one: accept 25% success
    rep = annex(lib, run, settings=AnnexSettings(min_success=0.25))
    by_name = {o["name"]: o for o in rep["options"]}
    assert set(by_name) == {"make_wood", "make_bridge"}, rep["split"]
    assert by_name["make_wood"]["termination"] == "inventory.wood=1"
    assert by_name["make_wood"]["initiation"] == "inventory.wood=0"
    bridge = by_name["make_bridge"]
    assert "inventory.iron 1->0" in bridge["effect"]
    assert bridge["effect"].endswith("inventory.bridge 0->1")
    assert "inventory.iron=1" in bridge["initiation"]
    assert bridge["initiation"].endswith("inventory.bridge=0")
    assert len(rep["split"]["subtasks"]) == len(rep["options"]) + len(rep["skipped"])
    # the two share the base network's weights but not their conditions
    a, b = (load_option(lib, n) for n in ("make_wood", "make_bridge"))
    assert a.layers_state().keys() == b.layers_state().keys()
    assert a.initiation.text() != b.initiation.text()
    lib.close()


def test_cli_annex_json_and_errors(plank_lib, capsys):
    lib, run = plank_lib
    path = str(lib.path)
    lib.close()
    assert main(["annex", str(run), "--db", path, "--json", "--name", "craft_plank"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["options"][0]["ref"] == "craft_plank@1"
    # the lineage names what the skill came from: the imitation tool and what it imitated
    assert main(["lineage", "craft_plank", "--db", path]) == 0
    assert "learnt by imitation of use_workshop0 (DAgger" in capsys.readouterr().out
    # the same run again: the same skill, found by provenance (the behaviour check samples,
    # and an unreliable option would pass it on too few states to reach the threshold)
    assert main(["annex", str(run), "--db", path]) == 2
    err = capsys.readouterr().err
    assert f"is craft_plank@1 again: annexed from run {run} with the same effect" in err
    assert main(["annex", str(run), "--db", path, "--force", "--json"]) == 0  # a new version
    assert json.loads(capsys.readouterr().out)["options"][0]["ref"] == "craft_plank@2"
    assert main(["annex", "999", "--db", path]) == 2
    assert "unknown run 999" in capsys.readouterr().err
    assert main(["annex", str(run), "--db", path, "--abstraction", "held-object"]) == 2
    assert "held-object" in capsys.readouterr().err


def test_run_without_base_network_is_refused(plank_lib):
    lib, _ = plank_lib
    run = lib.add_run(kind="train", env="craftworld", task="plank", config={"base": False})
    with pytest.raises(AnnexError, match="no base network"):
        annex(lib, run)
    # an index fit's run is no training run: said so, not "base=False"
    fit = lib.add_run(kind="index", env="craftworld", task="*", config={"tasks": 30})
    with pytest.raises(AnnexError, match=r"\(index\) is no training run"):
        annex(lib, fit)


def _add_run(lib, net, segs) -> int:
    from optlib.adaptation.config import for_env
    from optlib.adaptation.networks import numpy_state_dict

    cfg = for_env("craftworld", task="plank", options=["get_wood"], total_steps=1000).to_dict()
    cfg["architecture"] = {"base_actor": net.architecture()}
    return lib.add_run(
        kind="train",
        env="craftworld",
        task="plank",
        config=cfg,
        metrics={"steps": 1000},
        seed=0,
        artifacts={"base_actor": numpy_state_dict(net), "base_segments": segs},
    )


def test_annex_fits_the_key_so_retrieval_finds_the_new_option(plank_lib):
    from optlib.retrieval.index import fit_index, retrieve

    lib, run = plank_lib
    fit_index(lib, "craftworld", tasks=150, epochs=8, eval_tasks=60, seed=0)
    before = {r.name for r in retrieve(lib, "craftworld", "plank", seed=0)}
    assert "make_plank" not in before
    rep = annex(lib, run)
    key = rep["options"][0]["key"]
    assert key["fitted"] and key["new_recall"] >= 0.9
    # OI-HRL's labels from the agent's own successful episodes (no recipe, no probe of other
    # tasks): the run's plank instances where the base network crafted the plank
    usage = key["usage"]
    assert usage["rule"] == "appears in the agent's successful recorded episodes"
    assert usage["positives"] >= 10 and set(usage["tasks"]) == {"plank"}
    assert "make_plank@1" in lib.keys("craftworld")[0]
    got = retrieve(lib, "craftworld", "plank", seed=0)
    assert "make_plank" in {r.name for r in got}
    assert "get_wood" in {r.name for r in got}  # the old options are still retrieved


def test_a_symmetric_base_network_is_annexed_as_a_symmetric_option(plank_lib, plank_actor):
    """A ``base_symmetric`` run's option keeps averaging over the symmetric views: the loaded
    option's logits are the trained network's."""
    import torch

    from optlib.adaptation.networks import symmetric

    lib, run = plank_lib
    sym = symmetric(plank_actor, "craftworld", True)
    sym_run = _add_run(lib, sym, lib.run_artifact(run, "base_segments"))
    report = annex(lib, sym_run, name="sym_plank")
    opt = load_option(lib, report["options"][0]["ref"])
    assert isinstance(opt, NeuralOption) and opt.symmetries == "craftworld"
    from optlib.envs.craftworld import api

    env = api.make_env("plank")
    x = np.stack([env.reset(seed=s)[0] for s in range(4)]).astype(np.float32)
    with torch.no_grad():
        ref = sym(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(opt.logits(x), ref, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(opt.logits(x[0]), ref[0], rtol=1e-4, atol=1e-5)
