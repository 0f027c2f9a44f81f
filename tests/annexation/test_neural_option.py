"""Annexed options run wherever pre-encoded ones do: SMDP (both modes), export/import."""

from __future__ import annotations

import numpy as np
import pytest

from optlib.adaptation.neural_option import NeuralOption, load_option
from optlib.annexation.annex import annex
from optlib.core.errors import IntegrityError, InvalidInputError
from optlib.envs.catalog import family
from optlib.envs.options import Option
from optlib.envs.smdp import SMDPEnv
from optlib.library.store import OptionLibrary


def _play(option: Option, mode: str, seeds: range) -> list[tuple[bool, int, float]]:
    """get_wood, then ``option``: (plank made, primitive duration, reward) per world."""
    api = family("craftworld")
    out = []
    for s in seeds:
        env = SMDPEnv(api.make_env("plank"), [api.make_option("get_wood"), option], mode=mode)
        env.reset(seed=s)
        env.step(0)
        _, r, term, _, info = env.step(1)
        out.append((bool(term), int(info["duration"]), float(r)))
    return out


@pytest.mark.parametrize("mode", ["teleport", "primitive"])
def test_annexed_option_crafts_in_the_smdp(plank_lib, mode):
    lib, run = plank_lib
    annex(lib, run)
    opt = load_option(lib, "make_plank", seed=3)
    assert isinstance(opt, NeuralOption) and not opt.teleportable
    results = _play(opt, mode, range(40, 60))
    assert np.mean([t for t, _, _ in results]) >= 0.5
    assert all(1 <= d <= opt.max_steps for _, d, _ in results)
    # same seed, same behaviour
    assert _play(load_option(lib, "make_plank", seed=3), mode, range(40, 60)) == results


def test_export_import_round_trip(plank_lib, tmp_path):
    lib, run = plank_lib
    rep = annex(lib, run)
    ref = rep["options"][0]["ref"]
    lib.export(ref, tmp_path / "make_plank.optlib")
    with OptionLibrary.open(tmp_path / "other.db") as other:
        rec = other.import_(tmp_path / "make_plank.optlib")
        assert (rec.kind, rec.name, rec.version) == ("neural", "make_plank", 1)
        a, b = load_option(lib, ref, seed=1), load_option(other, rec.ref, seed=1)
        for k, v in a.layers_state().items():
            np.testing.assert_array_equal(v, b.layers_state()[k])
        assert a.initiation.to_spec() == b.initiation.to_spec()
        assert a.termination.text() == b.termination.text() == "inventory.plank=1"
        assert a.max_steps == b.max_steps
        assert _play(a, "teleport", range(5)) == _play(b, "teleport", range(5))


def test_pre_encoded_kinds_load_the_env_option(plank_lib):
    lib, _ = plank_lib
    opt = load_option(lib, "get_wood")
    assert opt is family("craftworld").make_option("get_wood")


def test_bad_weights_and_inputs(plank_lib):
    lib, run = plank_lib
    annex(lib, run)
    rec = lib.get("make_plank")
    w = lib.weights("make_plank")
    with pytest.raises(IntegrityError, match="actor"):
        NeuralOption.from_record(rec, {})
    bad = dict(w)
    bad["actor.net.2.weight"] = bad["actor.net.2.weight"][:, :10]
    with pytest.raises(IntegrityError, match="do not chain"):
        NeuralOption.from_record(rec, bad)
    opt = NeuralOption.from_record(rec, w)

    class Tiny:
        obs = np.zeros(7)

    with pytest.raises(InvalidInputError, match="expects 2091"):
        opt.policy(Tiny())
