"""Retired options: versions taken out of service and kept in the file.

A library only grows: versions are immutable and lineage, runs and keys point at them. So an
option that turned out wrong (an annexed skill that fails where it is offered, a near-copy that
crowds retrieval) is *retired* rather than deleted (table ``option_retirements``, one row per
retired version with why and when):

* every listing and every consumer of the library's options skips it: ``find`` (so ``optlib
  ls``, index fits, streams and annexation's duplicate check), and the stored indexes'
  retrieval (:func:`optlib.retrieval.index.load_index`);
* its record, weights, lineage and runs stay, and an explicit ref (``name@2``, a user's alias)
  still resolves, so what was measured with it can be read and rerun;
* ``latest`` follows service: it points at the newest version of a name that is not retired.
  Retiring that version moves ``latest`` to the newest one still in service (with none left,
  ``latest`` stays and the name is out of service); bringing a version back moves ``latest`` to
  it when it is the newest in service.

:class:`RetirementMixin` is mixed into :class:`~optlib.library.store.OptionLibrary` (it uses the
library's ``conn``, ``transaction()`` and the options mixin's ``_resolve_ids``, ``_move_alias``
and ``resolve``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from optlib.core.errors import InvalidInputError
from optlib.library.connection import named_rows
from optlib.library.records import _now, check_text

MAX_REASON = 1000
"""Longest reason a retirement records (characters)."""


def check_reason(reason: Any) -> str:
    """A retirement's reason: text of at most :data:`MAX_REASON` characters ('' for none)."""
    if not isinstance(reason, str):
        raise InvalidInputError(f"the reason must be text, got {type(reason).__name__}")
    if len(reason) > MAX_REASON:
        raise InvalidInputError(f"the reason is {len(reason)} characters (at most {MAX_REASON})")
    return check_text("the reason", reason)


class RetirementMixin:
    """Retiring option versions of an :class:`OptionLibrary` and bringing them back."""

    def retire(self, ref: str, reason: str = "") -> dict[str, Any]:
        """Take the option ``ref`` names out of service (module docstring). Returns ``{ref,
        reason, retired_at, latest}``: ``latest`` is the exact ref its name's ``latest`` points
        at afterwards. An option already retired is refused (InvalidInputError)."""
        reason = check_reason(reason)
        with self.transaction():
            ((oid, exact, _),) = self._resolve_ids([ref])
            if self._retirement(oid) is not None:
                raise InvalidInputError(
                    f"{exact} is already retired (`optlib retire {exact} --undo` brings it back)"
                )
            when = _now()
            self.conn.execute(
                "INSERT INTO option_retirements (option_id, reason, retired_at) VALUES (?, ?, ?)",
                (oid, reason, when),
            )
            latest = self._latest_in_service(exact.rpartition("@")[0], when)
        return {"ref": exact, "reason": reason, "retired_at": when, "latest": latest}

    def unretire(self, ref: str) -> dict[str, Any]:
        """Put the retired option ``ref`` back in service. Returns ``{ref, latest}`` as
        :meth:`retire` does; an option in service is refused (InvalidInputError)."""
        with self.transaction():
            ((oid, exact, _),) = self._resolve_ids([ref])
            cur = self.conn.execute("DELETE FROM option_retirements WHERE option_id = ?", (oid,))
            if cur.rowcount == 0:
                raise InvalidInputError(f"{exact} is not retired")
            latest = self._latest_in_service(exact.rpartition("@")[0], _now())
        return {"ref": exact, "latest": latest}

    def retirements(self, refs: Sequence[str] | None = None) -> dict[str, dict[str, str]]:
        """Exact ref -> ``{reason, retired_at}`` of the retired options among ``refs`` (default:
        every retired option, oldest retirement first)."""
        rows = named_rows(
            self.conn,
            "SELECT o.name AS name, o.version AS version, r.reason AS reason, "
            "r.retired_at AS retired_at, r.option_id AS id FROM option_retirements r "
            "JOIN options o ON o.id = r.option_id ORDER BY r.retired_at, o.name, o.version",
        ).fetchall()
        keep = None if refs is None else {oid for oid, _, _ in self._resolve_ids(list(refs))}
        return {
            f"{r['name']}@{r['version']}": {"reason": r["reason"], "retired_at": r["retired_at"]}
            for r in rows
            if keep is None or r["id"] in keep
        }

    def _retirement(self, option_id: int) -> tuple[str, str] | None:
        return self.conn.execute(
            "SELECT reason, retired_at FROM option_retirements WHERE option_id = ?", (option_id,)
        ).fetchone()

    def _latest_in_service(self, name: str, when: str) -> str:
        """Point ``latest`` of ``name`` at its newest version not retired (kept where it is if
        every version is); returns the exact ref it points at."""
        row = self.conn.execute(
            "SELECT id FROM options WHERE name = ? AND id NOT IN "
            "(SELECT option_id FROM option_retirements) ORDER BY version DESC LIMIT 1",
            (name,),
        ).fetchone()
        current = self.conn.execute(
            "SELECT option_id FROM aliases WHERE name = ? AND alias = 'latest'", (name,)
        ).fetchone()
        if row is not None and (current is None or current[0] != row[0]):
            self._move_alias(name, "latest", row[0], when)
        return self.resolve(name)
