"""docs/annexation.md and docs/streams.md stay true to the code they describe."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from optlib.cli.annex import annex_cmd
from optlib.cli.stream import stream_cmd
from optlib.streams import TASK_KEYS, TaskSpec

DOCS = Path(__file__).resolve().parents[2] / "docs"


def _options(cmd) -> set[str]:
    return {o for p in cmd.params for o in getattr(p, "opts", []) if o.startswith("--")} - {
        "--help"
    }


def test_annex_cli_reference_lists_every_option():
    text = (DOCS / "annexation.md").read_text()
    for opt in _options(annex_cmd):
        assert f"`{opt}`" in text, opt


def test_stream_docs_list_every_task_key_with_its_default():
    text = (DOCS / "streams.md").read_text()
    defaults = {f.name: f.default for f in dataclasses.fields(TaskSpec)}
    for key in TASK_KEYS:
        assert f"| `{key}` |" in text, key
    for key in ("steps", "top_p", "eval_episodes", "window", "log_every", "num_envs"):
        assert f"| `{key}` | {defaults[key]} |" in text, key
    for opt in _options(stream_cmd):
        assert opt in text, opt
