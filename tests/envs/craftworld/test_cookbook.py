"""The cookbook loader: the package file, and clear errors for broken files."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from optlib.core.errors import InvalidInputError
from optlib.envs.craftworld.cookbook import DEFAULT_PATH, load_cookbook
from optlib.envs.craftworld.env import CraftWorldEnv


def _write(tmp_path: Path, data: dict) -> Path:
    path = tmp_path / "cookbook.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _data() -> dict:
    return yaml.safe_load(DEFAULT_PATH.read_text())


def test_package_cookbook_has_the_thesis_kinds(book):
    assert book.n_kinds == 41
    assert len(book.environment) == 8 and len(book.primitives) == 10 and len(book.crafted) == 23
    assert len(book.goals) == 25
    plank = book.recipes[book.index["plank"]]
    assert [(book.kinds[r.at], [(book.kinds[k], n) for k, n in r.use]) for r in plank] == [
        ("workshop0", [("wood", 1)])
    ]
    axe = book.recipes[book.index["axe"]]
    assert [book.kinds[r.at] for r in axe] == ["workshop1", "workshop4"]
    assert book.guarded == {
        book.index["gold"]: book.index["water"],
        book.index["gem"]: book.index["stone"],
    }


def test_crafting_rule_prefers_the_most_specific_recipe(book):
    inv = [0] * book.n_kinds
    inv[book.index["wood"]] = inv[book.index["iron"]] = 1
    assert book.kinds[book.craft(book.index["workshop2"], inv).item] == "bridge"
    inv[book.index["iron"]] = 0
    assert book.craft(book.index["workshop2"], inv) is None  # paper there needs grass
    assert book.kinds[book.craft(book.index["workshop1"], inv).item] == "paper"


def test_needs_includes_tools_that_unlock_guards(book):
    names = lambda item: sorted(book.kinds[k] for k in book.needs(book.index[item]))  # noqa: E731
    assert names("plank") == ["wood"]
    assert names("gold") == ["gold", "iron", "wood"]  # the bridge over the water
    assert names("sword") == ["gem", "iron", "wood"]


def test_unknown_ingredient_is_named(tmp_path):
    data = _data()
    data["recipes"]["plank"] = [{"at": "workshop0", "use": {"unobtainium": 1}}]
    with pytest.raises(InvalidInputError, match="unknown ingredient 'unobtainium'"):
        load_cookbook(_write(tmp_path, data))


def test_duplicate_ingredients_workshop_pair_is_named(tmp_path):
    data = _data()
    data["recipes"]["rope"] = [{"at": "workshop0", "use": {"wood": 1}}]  # same as plank
    with pytest.raises(
        InvalidInputError, match=r"duplicate recipe \(wood at workshop0\).*'plank'.*'rope'"
    ):
        load_cookbook(_write(tmp_path, data))


@pytest.mark.parametrize(
    "edit, message",
    [
        (
            lambda d: d["recipes"].update(plank=[{"at": "wood", "use": {"wood": 1}}]),
            "not a workshop",
        ),
        (
            lambda d: d["recipes"].update(plank=[{"at": "workshop9", "use": {"wood": 1}}]),
            "'workshop9' is not a known kind",
        ),
        (
            lambda d: d["recipes"].update(plank=[{"at": "workshop0", "use": {"wood": 0}}]),
            "positive count",
        ),
        (
            lambda d: d["recipes"].update(plank=[{"at": "workshop0", "use": {"water": 1}}]),
            "unknown ingredient 'water'",
        ),
        (lambda d: d.pop("world"), "missing the 'world' section"),
        (lambda d: d.pop("primitives"), "'primitives' must be a list"),
        (lambda d: d["primitives"].append("wood"), "kind 'wood' is listed twice"),
        (lambda d: d["world"]["guarded"].update(gold="lava"), "'lava' is not a known kind"),
    ],
)
def test_malformed_cookbooks_are_refused(tmp_path, edit, message):
    data = _data()
    edit(data)
    with pytest.raises(InvalidInputError, match=message):
        load_cookbook(_write(tmp_path, data))


def test_unreadable_or_invalid_files(tmp_path):
    with pytest.raises(InvalidInputError, match="cannot read cookbook"):
        load_cookbook(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("recipes: [unclosed")
    with pytest.raises(InvalidInputError, match="not valid YAML"):
        load_cookbook(bad)


def test_env_builds_from_another_cookbook(tmp_path):
    data = _data()
    data["recipes"]["torch"] = [{"at": "workshop3", "use": {"stick": 1, "clay": 1}}]
    env = CraftWorldEnv("torch", cookbook=_write(tmp_path, data))
    obs, _ = env.reset(seed=0)
    assert env.book.n_kinds == 42 and obs.shape == (51 * 42,)
    assert env.observation_space.contains(obs)


def test_a_cookbook_without_guarded_primitives(tmp_path):
    data = _data()
    del data["world"]["guarded"]
    env = CraftWorldEnv("bridge", cookbook=_write(tmp_path, data))
    env.reset(seed=0)
    assert env.book.guarded == {} and len(env.book.goals) == 23
    grid = env.state.grid
    # gold and gem are then ordinary distractors in the open, and no pocket walls are built
    assert (grid == env.book.index["gold"] + 1).sum() == 2
    assert (grid == env.book.index["water"] + 1).sum() == 0
