"""docs/retrieval.md stays true to the code: CLI options and the public signatures."""

import inspect
import re
from pathlib import Path

import click
import pytest

from optlib.cli.main import cli
from optlib.retrieval import index as I
from optlib.retrieval import keys as K
from optlib.retrieval import usage as U

DOC = (Path(__file__).resolve().parents[2] / "docs" / "retrieval.md").read_text()


@pytest.mark.parametrize(
    "path",
    [
        ("index", "fit"),
        ("index", "show"),
        ("index", "roles"),
        ("index", "scale"),
        ("retrieve",),
        ("bench", "retrieval"),
    ],
)
def test_every_cli_option_is_documented(path):
    cmd: click.Command = cli
    for p in path:
        cmd = cmd.commands[p]
    row = next(line for line in DOC.splitlines() if line.startswith(f"| `optlib {' '.join(path)}`"))
    for param in cmd.params:
        if isinstance(param, click.Option):
            assert any(f"`{o}" in row for o in param.opts), (path, param.opts)


def _doc_signature(name: str) -> str:
    m = re.search(rf"^{name}\((.*?)\) ->", DOC, re.S | re.M)
    assert m, f"{name} missing from the API block"
    return " ".join(m.group(1).split())


@pytest.mark.parametrize(
    "fn", [I.fit_index, I.load_index, I.retrieve, K.fit_option_key, U.add_usage_labels]
)
def test_public_signatures_match(fn):
    doc = _doc_signature(fn.__name__)
    for name, p in inspect.signature(fn).parameters.items():
        if p.default is inspect.Parameter.empty:
            assert re.search(rf"\b{name}\b", doc), (fn.__name__, name)
        else:
            assert f"{name}={p.default!r}".replace("'", '"') in doc.replace("'", '"'), (
                fn.__name__,
                name,
                p.default,
            )


def test_defaults_table_is_the_code():
    for env in ("craftworld", "kitchen", "minigrid"):
        d = I.fit_defaults(env)
        assert str(d["tasks"]) in DOC and str(d["epochs"]) in DOC, env
