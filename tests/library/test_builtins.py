"""Built-in registration: every env family's pre-encoded options, stored once, with provenance."""

from __future__ import annotations

import pytest

from optlib.envs.builtins import builtin_specs
from optlib.envs.catalog import ENV_FAMILIES, family
from optlib.library import register_options


def test_registers_every_family_once(lib):
    added = register_options(lib, builtin_specs())
    assert added == sum(len(family(f).option_specs()) for f in ENV_FAMILIES)
    for fam in ENV_FAMILIES:
        got = {r.name: r for r in lib.find(env=fam)}
        specs = family(fam).option_specs()
        assert set(got) == {s["name"] for s in specs}
        for s in specs:
            rec = got[s["name"]]
            assert rec.version == 1 and rec.kind == s.get("kind", "scripted")
            assert isinstance(rec.initiation, dict) and isinstance(rec.action_space, dict)
            assert rec.metadata["builtin"] is True
            assert lib.lineage(rec.name)["lineage"]["source"] == f"optlib.envs.{fam}.api"
    assert register_options(lib, builtin_specs()) == 0  # idempotent
    assert lib.count() == added


def test_existing_names_are_left_alone(lib):
    fam = ENV_FAMILIES[0]
    first = family(fam).option_specs()[0]["name"]
    mine = lib.add(first, env=fam, kind="neural", description="my own")
    register_options(lib, builtin_specs([fam]))
    assert lib.get(first) == mine
    assert len(lib.find(env=fam)) == len(family(fam).option_specs())


def test_excluded_names_are_not_registered(lib):
    register_options(lib, builtin_specs(["craftworld"], exclude=["use_workshop0"]))
    assert not lib.exists("use_workshop0") and lib.exists("get_wood")


def test_an_unknown_family_raises():
    with pytest.raises(Exception, match="nope"):
        builtin_specs(["nope"])
