"""The config's homes: the thesis's algorithm, ``run`` and one section per extension; every
name (dotted, flat, a section's table) reaches the same field; stored configs old and new."""

from __future__ import annotations

import dataclasses

import pytest

from optlib.adaptation.config import (
    FLAT_NAMES,
    SECTIONS,
    AgentConfig,
    canonical,
    field_names,
    for_env,
    preset,
    stored_field,
)
from optlib.core.errors import InvalidInputError


def test_every_flat_name_has_one_dotted_home():
    assert set(FLAT_NAMES.values()) <= set(field_names())
    assert len(set(FLAT_NAMES.values())) == len(FLAT_NAMES)
    moved = {n for n in field_names() if "." in n}
    assert moved == set(FLAT_NAMES.values())  # every nested field kept its old flat name
    core = [f.name for f in dataclasses.fields(AgentConfig) if f.name not in SECTIONS]
    assert len(core) <= 25 and "batched" not in core and "fused" not in core


def test_flat_dotted_and_table_names_build_the_same_config():
    a = for_env("craftworld", base_sil=True, sil_batch=16, seed=3, mask_backtrack=True)
    b = for_env(
        "craftworld",
        **{"sil.enabled": True, "sil.batch": 16, "run.seed": 3},
        masks={"backtrack": True},
    )
    assert a == b and a.sil.batch == 16 and a.run.seed == 3 and a.masks.backtrack
    assert a.replace(seed=4).run.seed == 4 and a.replace(seed=4).sil.batch == 16
    assert a.replace(sil={"updates": 2}).sil == dataclasses.replace(a.sil, updates=2)
    assert canonical({"offpolicy": True, "offpolicy.coef": 0.5}) == {
        "offpolicy.enabled": True,
        "offpolicy.coef": 0.5,
    }


def test_saved_config_is_nested_and_reads_back_old_flat_form_too():
    cfg = for_env("kitchen", **preset("default", "kitchen"))
    d = cfg.to_dict()
    assert d["run"]["total_steps"] == 1_500_000 and d["masks"]["unavailable"] is True
    assert AgentConfig.from_dict(d) == cfg
    old = {"env": "kitchen", "seed": 2, "total_steps": 10, "base_sil": False, "fused": True}
    old |= {"batched": False, "mask_unavailable": True, "base_epochs": 2}
    got = AgentConfig.from_dict(old)
    assert (got.run.seed, got.run.total_steps, got.masks.unavailable, got.passes.epochs) == (
        2,
        10,
        True,
        2,
    )
    for name in ("masks.unavailable", "mask_unavailable"):
        assert stored_field(old, name) is True and stored_field(got.to_dict(), name) is True


@pytest.mark.parametrize(
    "d, match",
    [
        ({"bogus": 1}, "unknown config field"),
        ({"sil": {"bogus": 1}}, "unknown config field.*sil.bogus"),
        ({"sil.batch": 0}, r"sil.batch must be in \[1, 100000\]"),
        ({"run": {"seed": "3"}}, "run.seed must be int"),
        ({"passes.clip": 1.0}, "passes.clip must be in"),
        ({"offpolicy": True}, "offpolicy learning needs mode='primitive'"),
        ({"base_shared_critic": True, "base_sil": True}, "base_shared_critic cannot be combined"),
    ],
)
def test_bad_fields_are_refused_by_their_home(d, match):
    with pytest.raises(InvalidInputError, match=match):
        AgentConfig.from_dict(d)


def test_stream_config_tables_take_dotted_names():
    from optlib.streams.spec import TaskSpec, task_config

    spec = TaskSpec(task="plank", config={"sil": {"batch": 8}, "base_lr_final": 5e-4})
    cfg = task_config("craftworld", spec, ["get_wood"], 1)
    assert cfg.sil.batch == 8 and cfg.schedule.base_lr_final == 5e-4 and cfg.run.seed == 1
    with pytest.raises(InvalidInputError, match="not settable here"):
        task_config("craftworld", TaskSpec(task="plank", config={"run": {"seed": 2}}), [], 1)


def test_annexation_reads_the_masks_of_stored_runs_old_and_new():
    from optlib.adaptation.noop import option_rules

    new = for_env("craftworld", mask_backtrack=True, mask_revisit=8).to_dict()
    old = {"env": "craftworld", "mask_backtrack": True, "mask_revisit": 8}
    assert option_rules(new) == option_rules(old)
    assert option_rules(new)["back_moves"] is not None and option_rules(new)["revisit"] == 8
    assert len(option_rules(new)["move_offsets"]) == 5
    plain = option_rules(for_env("craftworld").to_dict())
    assert plain["back_moves"] is None and plain["move_offsets"] is None
    assert plain["revisit"] == 0 and not plain["mask_repeated_noop"]
