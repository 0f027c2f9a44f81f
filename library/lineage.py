"""Lineage: where an option version came from (parents, task, run, seed, steps, code version).

:class:`LineageMixin` is mixed into :class:`~optlib.library.store.OptionLibrary` (it uses the
library's ``conn`` and the options mixin's ``_row``).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

from optlib.core.errors import InvalidInputError, NotFoundError
from optlib.core.version import code_version
from optlib.library.connection import named_rows
from optlib.library.records import _check_int, _dumps, _loads, check_text, parse_ref

_LINEAGE_FIELDS = ("parents", "task", "run_id", "seed", "steps", "code_version")
"""The lineage keys with a column of their own; any other key is kept in ``extra``."""


class LineageMixin:
    """The lineage of an :class:`OptionLibrary`'s options."""

    def _check_lineage(self, name: str, lineage: dict | None) -> dict[str, Any]:
        """Validate ``lineage`` of a new version of ``name`` into its column values."""
        lineage = dict(lineage or {})
        if not isinstance(lineage, dict):
            raise InvalidInputError(f"lineage of {name} must be a dict")
        parents = lineage.pop("parents", None) or []
        if isinstance(parents, str) or not isinstance(parents, Sequence):
            raise InvalidInputError(f"lineage parents of {name} must be a list of option refs")
        for p in parents:
            parse_ref(p)
        task = lineage.pop("task", None)
        if task is not None and not isinstance(task, str):
            raise InvalidInputError(f"lineage task of {name} must be a string")
        if task is not None:
            check_text(f"lineage task of {name}", task)
        cv = lineage.pop("code_version", None) or code_version()
        if not isinstance(cv, str):
            raise InvalidInputError(f"lineage code_version of {name} must be a string")
        check_text(f"lineage code_version of {name}", cv)
        return {
            "parents": list(parents),
            "task": task,
            "run_id": _check_int(f"lineage run_id of {name}", lineage.pop("run_id", None)),
            "seed": _check_int(f"lineage seed of {name}", lineage.pop("seed", None)),
            "steps": _check_int(f"lineage steps of {name}", lineage.pop("steps", None), minimum=0),
            "code_version": cv,
            "extra": _dumps(f"lineage of {name}", lineage),
        }

    def _insert_lineage(self, option_id: int, lin: dict[str, Any]) -> None:
        """Store the lineage row of a new option row (``lin`` as :meth:`_check_lineage` gives)."""
        self.conn.execute(
            "INSERT INTO lineage (option_id, parents, task, run_id, seed, steps, "
            "code_version, extra) VALUES (:option_id, :parents, :task, :run_id, :seed, :steps, "
            ":code_version, :extra)",
            {**lin, "option_id": option_id, "parents": json.dumps(lin["parents"])},
        )

    def _lineage_row(self, option_id: int) -> dict[str, Any]:
        row = named_rows(
            self.conn,
            f"SELECT {', '.join(_LINEAGE_FIELDS)}, extra FROM lineage WHERE option_id = ?",
            (option_id,),
        ).fetchone()
        if row is None:
            return {"parents": []}
        what = f"lineage of option row {option_id}"
        out = {k: row[k] for k in _LINEAGE_FIELDS}
        out["parents"] = _loads(f"{what}: parents", row["parents"], list)
        out.update(_loads(f"{what}: extra", row["extra"]))
        return out

    def annexed_from(self) -> dict[int, list[str]]:
        """Run id -> the exact refs of the options whose lineage names that run (what a training
        run's annexation, a stream step or an import recorded), oldest first."""
        out: dict[int, list[str]] = {}
        for r in named_rows(
            self.conn,
            "SELECT l.run_id AS run_id, o.name AS name, o.version AS version FROM lineage l "
            "JOIN options o ON o.id = l.option_id WHERE l.run_id IS NOT NULL ORDER BY o.id",
        ):
            out.setdefault(r["run_id"], []).append(f"{r['name']}@{r['version']}")
        return out

    def lineage_record(self, ref: str) -> dict[str, Any]:
        """The option's own lineage record (parents, task, run...), without its ancestors'."""
        return self._lineage_row(self._row(ref)["id"])

    def lineage(self, ref: str) -> dict:
        """The option's ancestry: ``{"ref", "lineage": {...}, "parents": [subtrees]}``.

        Each ancestor is expanded once, where a walk parents-in-order first meets it; met
        again (two parents sharing a grandparent), it appears as ``{"ref", "repeat": True,
        "lineage": {}, "parents": []}``, so the tree grows with the library, not with the
        number of paths through it (which doubles each generation). A parent that is not in
        this library (e.g. after an import) appears as ``{"ref", "missing": True, ...}``, and
        a retired version (``optlib.library.retirement``) carries ``"retired": True``.
        The walk keeps its own stack: a chain of thousands of generations is fine.
        """
        row = self._row(ref)
        root: dict[str, Any] = {"ref": f"{row['name']}@{row['version']}", "parents": []}
        expanded: set[int] = set()
        retired = {r[0] for r in self.conn.execute("SELECT option_id FROM option_retirements")}
        stack: list[tuple[int, dict[str, Any]]] = [(row["id"], root)]
        while stack:
            option_id, node = stack.pop()
            if option_id in expanded:  # met before (or a cycle in a hand-edited file)
                node.update(lineage={}, repeat=True)
                continue
            expanded.add(option_id)
            node["lineage"] = lin = self._lineage_row(option_id)
            if option_id in retired:
                node["retired"] = True
            todo = []
            for parent in lin.get("parents", []):
                try:
                    prow = self._row(parent)
                except (NotFoundError, InvalidInputError):
                    child = {"ref": parent, "missing": True, "lineage": {}, "parents": []}
                    node["parents"].append(child)
                    continue
                child = {"ref": f"{prow['name']}@{prow['version']}", "parents": []}
                node["parents"].append(child)
                todo.append((prow["id"], child))
            stack.extend(reversed(todo))  # popped in the parents' order
        return root
