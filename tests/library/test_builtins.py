"""register_builtin_options: the pre-encoded options of every importable env family."""

from __future__ import annotations

import importlib

from optlib.envs.catalog import ENV_FAMILIES
from optlib.library import register_builtin_options
from optlib.library.builtins import _family_api


def _available() -> dict[str, list[dict]]:
    out = {}
    for fam in ENV_FAMILIES:
        api = _family_api(fam)
        if api is not None:
            out[fam] = api.option_specs()
    return out


def test_registers_every_importable_family_once(lib):
    specs = _available()
    added = register_builtin_options(lib)
    assert added == sum(len(s) for s in specs.values())
    for fam, rows in specs.items():
        got = {r.name: r for r in lib.find(env=fam)}
        assert set(got) == {s["name"] for s in rows}
        for s in rows:
            rec = got[s["name"]]
            assert rec.version == 1 and rec.kind == s.get("kind", "scripted")
            assert isinstance(rec.initiation, dict) and isinstance(rec.action_space, dict)
            assert rec.metadata["builtin"] is True
    assert register_builtin_options(lib) == 0  # idempotent
    assert lib.count() == added


def test_existing_names_are_left_alone(lib):
    specs = _available()
    if not specs:  # no env family is importable yet: nothing to register
        assert register_builtin_options(lib) == 0
        return
    fam, rows = next(iter(specs.items()))
    mine = lib.add(rows[0]["name"], env=fam, kind="neural", description="my own")
    register_builtin_options(lib)
    assert lib.get(rows[0]["name"]) == mine
    assert len(lib.find(env=fam)) == len(rows)


def test_missing_family_module_is_skipped():
    for fam in ENV_FAMILIES:
        try:
            importlib.import_module(f"optlib.envs.{fam}.api")
        except ModuleNotFoundError:
            assert _family_api(fam) is None
        else:
            assert _family_api(fam) is not None
