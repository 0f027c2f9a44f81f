"""What an option does (its role) and how reliable it is (its recorded evaluation success).

Retrieval returns one option per needed *role*: options of one role do the same thing (an older
version, a copy annexed twice, a learned option doing what a pre-encoded one does), and of
those the most reliable one is offered. The library holds both facts without knowing them in
advance:

* **roles** (table ``option_roles``): a recorded role per option version, with its source
  (``declared`` by a caller, ``behaviour`` from running the option, ``keys`` from the retrieval
  index, whose affinities for it coincide with another option's) and its evidence. An option
  without a row has the role of the newest other version of its name that has one, else its
  name: versions of a name do the same thing unless told otherwise.
* **evaluations** (table ``option_evaluations``, append-only): recorded evaluation successes.
  An option's success is its latest recorded evaluation, else the success from its training
  starts that annexation records in its metadata (``metadata.evaluation.training_starts
  .success``), else unknown (``None``).

:class:`RolesMixin` is mixed into :class:`~optlib.library.store.OptionLibrary` (it uses the
library's ``conn``, ``transaction()``, the options mixin's ``_resolve_ids`` and the runs
mixin's ``_check_run``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import Any

from optlib.core.errors import InvalidInputError
from optlib.library.connection import named_rows
from optlib.library.records import (
    _IDENT_RE,
    _NAME_RE,
    _check_int,
    _check_str,
    _dumps,
    _now,
)
from optlib.library.schema import ROLE_SOURCES

ANNEX_SUCCESS_PATH = "$.evaluation.training_starts.success"
"""Where annexation records an option's success from its training starts (its metadata)."""


def check_role(role: Any) -> str:
    """Validate a role: spelt like an option name (by convention the name of an option of it)."""
    return _check_str("role", role, _NAME_RE)


class RolesMixin:
    """The roles and recorded evaluations of an :class:`OptionLibrary`."""

    # -- roles -------------------------------------------------------------------------------
    def set_role(
        self,
        ref: str,
        role: str,
        *,
        source: str = "declared",
        evidence: dict | None = None,
    ) -> str:
        """Record that option ``ref`` has ``role`` (replacing its recorded role, if any);
        returns the exact ref. ``source``: one of ``declared``, ``behaviour``, ``keys``;
        ``evidence``: why (JSON object), e.g. the index and the agreement behind a ``keys``
        role."""
        check_role(role)
        if source not in ROLE_SOURCES:
            raise InvalidInputError(
                f"unknown role source {source!r} (one of {', '.join(ROLE_SOURCES)})"
            )
        evidence_s = _dumps(f"evidence of the role of {ref}", evidence)
        with self.transaction():
            ((oid, exact, _),) = self._resolve_ids([ref])
            self.conn.execute(
                "INSERT INTO option_roles (option_id, role, source, evidence, updated_at) "
                "VALUES (?, ?, ?, ?, ?) ON CONFLICT (option_id) DO UPDATE SET "
                "role = excluded.role, source = excluded.source, evidence = excluded.evidence, "
                "updated_at = excluded.updated_at",
                (oid, role, source, evidence_s, _now()),
            )
        return exact

    def clear_role(self, ref: str) -> bool:
        """Forget the recorded role of ``ref`` (it falls back to its name's); True if it had one."""
        with self.transaction():
            ((oid, _, _),) = self._resolve_ids([ref])
            cur = self.conn.execute("DELETE FROM option_roles WHERE option_id = ?", (oid,))
            return cur.rowcount > 0

    def _option_ids(self, refs: Sequence[str] | None) -> list[tuple[int, str, str, int]]:
        """``[(option_id, exact ref, name, version)]`` of ``refs`` (every option when None)."""
        if refs is None:
            rows = self.conn.execute("SELECT id, name, version FROM options ORDER BY id")
            return [(i, f"{n}@{v}", n, v) for i, n, v in rows]
        if isinstance(refs, str):
            raise InvalidInputError("refs must be a list of option refs, not one string")
        out = []
        for oid, exact, _ in self._resolve_ids(list(refs)):
            name, _, v = exact.rpartition("@")
            out.append((oid, exact, name, int(v)))
        return out

    def role_records(self, refs: Sequence[str] | None = None) -> dict[str, dict[str, Any]]:
        """Exact ref -> ``{role, source, evidence, from, updated_at}`` for ``refs`` (default:
        every option). ``source`` is ``name`` for an option without a recorded role (its role is
        its name), and ``from`` the exact ref whose row gave the role (another version of the
        name, or the option itself; None for ``name``)."""
        rows = named_rows(
            self.conn,
            "SELECT r.option_id AS id, o.name AS name, o.version AS version, r.role AS role, "
            "r.source AS source, r.evidence AS evidence, r.updated_at AS updated_at "
            "FROM option_roles r JOIN options o ON o.id = r.option_id",
        ).fetchall()
        by_id = {r["id"]: r for r in rows}
        by_name: dict[str, Any] = {}
        for r in rows:  # the newest version of a name with a recorded role
            have = by_name.get(r["name"])
            if have is None or r["version"] > have["version"]:
                by_name[r["name"]] = r
        out: dict[str, dict[str, Any]] = {}
        for oid, exact, name, _ in self._option_ids(refs):
            r = by_id.get(oid) or by_name.get(name)
            if r is None:
                out[exact] = {
                    "role": name,
                    "source": "name",
                    "evidence": {},
                    "from": None,
                    "updated_at": None,
                }
                continue
            out[exact] = {
                "role": r["role"],
                "source": r["source"],
                "evidence": json.loads(r["evidence"]),
                "from": f"{r['name']}@{r['version']}",
                "updated_at": r["updated_at"],
            }
        return out

    def roles(self, refs: Sequence[str] | None = None) -> dict[str, str]:
        """Exact ref -> role for ``refs`` (default: every option); see :meth:`role_records`."""
        return {k: v["role"] for k, v in self.role_records(refs).items()}

    # -- evaluations -------------------------------------------------------------------------
    def record_evaluation(
        self,
        ref: str,
        success: float,
        *,
        episodes: int | None = None,
        source: str = "",
        run_id: int | None = None,
    ) -> int:
        """Record an evaluation of option ``ref`` (success in [0, 1], over ``episodes``; from
        run ``run_id``); returns its id. Evaluations are never changed: the latest one is the
        option's success."""
        if isinstance(success, bool) or not isinstance(success, (int, float)):
            raise InvalidInputError(f"success of {ref} must be a number, got {success!r}")
        success = float(success)
        if not (math.isfinite(success) and 0.0 <= success <= 1.0):
            raise InvalidInputError(f"success of {ref} must be in [0, 1], got {success!r}")
        episodes = _check_int(f"episodes of the evaluation of {ref}", episodes, minimum=0)
        run_id = _check_int(f"run_id of the evaluation of {ref}", run_id)
        if not isinstance(source, str) or (source and not _IDENT_RE.fullmatch(source)):
            raise InvalidInputError(f"invalid evaluation source {source!r}")
        with self.transaction():
            ((oid, _, _),) = self._resolve_ids([ref])
            if run_id is not None:
                self._check_run(run_id)
            cur = self.conn.execute(
                "INSERT INTO option_evaluations (option_id, success, episodes, source, run_id, "
                "created_at) VALUES (?, ?, ?, ?, ?, ?)",
                (oid, success, episodes, source, run_id, _now()),
            )
            return int(cur.lastrowid)

    def evaluations(self, ref: str) -> list[dict[str, Any]]:
        """The recorded evaluations of ``ref``, oldest first."""
        ((oid, exact, _),) = self._resolve_ids([ref])
        rows = named_rows(
            self.conn,
            "SELECT id, success, episodes, source, run_id, created_at FROM option_evaluations "
            "WHERE option_id = ? ORDER BY id",
            (oid,),
        )
        return [{"ref": exact, **dict(r)} for r in rows.fetchall()]

    def success(self, refs: Sequence[str] | None = None) -> dict[str, float | None]:
        """Exact ref -> recorded evaluation success (the latest evaluation, else annexation's
        success from the training starts in the option's metadata, else None)."""
        latest = dict(
            self.conn.execute(
                "SELECT option_id, success FROM option_evaluations WHERE id IN "
                "(SELECT MAX(id) FROM option_evaluations GROUP BY option_id)"
            ).fetchall()
        )
        annexed = {}
        for oid, v in self.conn.execute(
            "SELECT id, json_extract(metadata, ?) FROM options "
            "WHERE json_type(metadata, ?) IN ('real', 'integer')",
            (ANNEX_SUCCESS_PATH, ANNEX_SUCCESS_PATH),
        ):
            if 0.0 <= float(v) <= 1.0:
                annexed[oid] = float(v)
        out: dict[str, float | None] = {}
        for oid, exact, _, _ in self._option_ids(refs):
            out[exact] = latest.get(oid, annexed.get(oid))
        return out
