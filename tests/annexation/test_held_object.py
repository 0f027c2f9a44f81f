"""The Kitchen's held-object abstraction: put-on-countertop learnt with a Bottle works with a Mug."""

from __future__ import annotations

import pytest

from optlib.adaptation.neural_option import load_option
from optlib.annexation.annex import AnnexSettings, annex, prepare
from optlib.annexation.errors import DuplicateOptionError
from optlib.annexation.evaluate import evaluate_option
from optlib.annexation.starts import oracle_start_states
from optlib.library.store import OptionLibrary
from optlib.streams import prepare_library

BOTTLE = "put_crockery_bottle_on_table_countertop-v000"
MUG = "serve_beverage_coffee_on_table_countertop-v002"


@pytest.fixture(scope="module")
def kitchen_lib(tmp_path_factory, imitation):
    lib = OptionLibrary.open(tmp_path_factory.mktemp("kitchen") / "lib.db")
    prepare_library(lib, "kitchen", ["puton_countertop"])
    run = imitation.add_run(lib, BOTTLE, ["pickup_bottle"], env="kitchen", worlds=100)
    yield lib, run
    lib.close()


def test_bottle_skill_is_object_agnostic(kitchen_lib):
    lib, run = kitchen_lib
    settings = AnnexSettings(eval_worlds=10)
    rep = annex(
        lib,
        run,
        abstraction="held-object",
        name="put_held_on_countertop",
        settings=settings,
        fit_key=False,
    )
    (o,) = rep["options"]
    # the effect says "the object held at the start ends on the CounterTop", for any object
    assert o["termination"] == "held.in.CounterTop=1"
    assert o["initiation"].startswith("holding=1")
    assert rep["distilled"]["argmax_agreement"] >= 0.9  # student on abstract obs ~ teacher
    opt = load_option(lib, "put_held_on_countertop")
    assert opt.abstraction.name == "held-object" and opt.lift["type"] == "held"
    # the check knows the mug recipe (an oracle of the test, never of annex)
    mug_starts = oracle_start_states(
        "kitchen", MUG, ["pickup_mug", "fill_mug_with_coffee"], worlds=10, seed=1
    )
    ev = evaluate_option("kitchen", MUG, opt, mug_starts)
    assert ev["training_starts"]["initiated"] == 1.0  # it starts while holding the Mug
    assert ev["training_starts"]["success"] >= 0.6

    # Without the abstraction the same run gives a Bottle-only option: it never starts with a
    # Mug; and it repeats the option just annexed, so annex refuses it as a near-duplicate.
    with pytest.raises(DuplicateOptionError, match="put_held_on_countertop@1"):
        annex(lib, run, abstraction="none", settings=settings, fit_key=False)
    _, plans, _ = prepare(lib, run, abstraction="none", force=True, settings=settings)
    assert plans[0].subtask.termination.text() == "Bottle.in.CounterTop=1"
    ev_raw = evaluate_option("kitchen", MUG, plans[0].option, mug_starts)
    assert ev_raw["training_starts"]["initiated"] == 0.0
