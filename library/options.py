"""Options, their versions, aliases and refs: the one insert path, look-ups, ``find`` and aliases.

:class:`OptionsMixin` is mixed into :class:`~optlib.library.store.OptionLibrary`; it uses the
library's ``conn``, ``path``, ``readonly`` and ``transaction()``, and the weights, lineage and
runs mixins for the rows an option version writes beside its own.
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from optlib.core.errors import InvalidInputError, NotFoundError
from optlib.core.names import fold
from optlib.library import tensors as _tensors
from optlib.library.connection import named_rows
from optlib.library.errors import ReadOnlyError
from optlib.library.records import (
    _IDENT_RE,
    _OPTION_COLS,
    INT64_MAX,
    OptionRecord,
    _check_str,
    _dumps,
    _now,
    _record,
    _tags,
    check_action_space,
    check_condition,
    check_name,
    check_settable_alias,
    check_text,
    parse_ref,
)
from optlib.library.schema import OPTION_KINDS

# Above this many refs, resolve them from one scan of the options table instead of one query each.
_BULK_RESOLVE = 64
_JSON_FIELDS = ("abstraction_params", "action_space", "initiation", "termination", "metadata")
_FIELD_DEFAULTS: dict[str, Any] = {
    "description": "",
    "abstraction": "none",
    "abstraction_params": None,
    "action_space": None,
    "initiation": None,
    "termination": None,
    "tags": (),
    "metadata": None,
}
"""An option's fields besides ``env`` and ``kind``, with ``add``'s defaults."""


class OptionsMixin:
    """Options, versions, aliases and refs of an :class:`OptionLibrary`."""

    # -- refs -------------------------------------------------------------------------------
    def _row(self, ref: str) -> sqlite3.Row:
        """The option row (columns :data:`_OPTION_COLS`, read by name) a ref names."""
        name, version, alias = parse_ref(ref)
        if version is not None:
            row = named_rows(
                self.conn,
                f"SELECT {_OPTION_COLS} FROM options WHERE name = ? AND version = ?",
                (name, version),
            ).fetchone()
        else:
            row = named_rows(
                self.conn,
                f"SELECT {_OPTION_COLS} FROM options WHERE id = "
                "(SELECT option_id FROM aliases WHERE name = ? AND alias = ?)",
                (name, alias),
            ).fetchone()
        if row is None:
            raise self._not_found(ref, name, version, alias)
        return row

    def _not_found(
        self, ref: str, name: str, version: int | None, alias: str | None
    ) -> NotFoundError:
        latest = self.conn.execute(
            "SELECT MAX(version) FROM options WHERE name = ?", (name,)
        ).fetchone()[0]
        if latest is None:
            return self._unknown(name)
        if version is not None:
            return NotFoundError(f"option {ref!r} not found: {name} has versions 1..{latest}")
        return NotFoundError(f"option {ref!r} not found: {name} has no alias {alias!r}")

    def resolve(self, ref: str) -> str:
        """The exact ``name@version`` a ref points at."""
        row = self._row(ref)
        return f"{row['name']}@{row['version']}"

    def _resolve_ids(self, refs: Sequence[str]) -> list[tuple[int, str, str]]:
        """``[(option_id, "name@v", env)]`` for refs, in order (NotFoundError on the first miss)."""
        if len(refs) <= _BULK_RESOLVE:
            out = []
            for ref in refs:
                row = self._row(ref)
                out.append((row["id"], f"{row['name']}@{row['version']}", row["env"]))
            return out
        by_version = {
            (r["name"], r["version"]): (r["id"], r["env"])
            for r in named_rows(self.conn, "SELECT id, name, version, env FROM options")
        }
        by_alias = {
            (r["name"], r["alias"]): (r["id"], r["version"], r["env"])
            for r in named_rows(
                self.conn,
                "SELECT a.name AS name, a.alias AS alias, o.id AS id, o.version AS version, "
                "o.env AS env FROM aliases a JOIN options o ON o.id = a.option_id",
            )
        }
        out = []
        for ref in refs:
            name, version, alias = parse_ref(ref)
            if version is not None:
                hit = by_version.get((name, version))
                if hit is not None:
                    out.append((hit[0], f"{name}@{version}", hit[1]))
                    continue
            else:
                hit2 = by_alias.get((name, alias))
                if hit2 is not None:
                    out.append((hit2[0], f"{name}@{hit2[1]}", hit2[2]))
                    continue
            raise self._not_found(ref, name, version, alias)
        return out

    # -- options ----------------------------------------------------------------------------
    def add(
        self,
        name: str,
        *,
        env: str,
        kind: str,
        description: str = "",
        abstraction: str = "none",
        abstraction_params: dict | None = None,
        action_space: dict | None = None,
        initiation: dict | None = None,
        termination: dict | None = None,
        tags: Sequence[str] = (),
        weights: Mapping[str, np.ndarray] | None = None,
        lineage: dict | None = None,
        metadata: dict | None = None,
    ) -> OptionRecord:
        """Add a new immutable version of option ``name`` (version 1 if new) and move ``latest``.

        ``weights`` are stored as one safetensors blob with its sha256; ``lineage`` may hold
        ``parents`` (refs, resolved to exact versions), ``task``, ``run_id`` (a run of this
        library), ``seed``, ``steps``, ``code_version`` (default: this code's) and any extra
        keys. Everything is validated before anything is written.
        """
        fields = {
            "env": env,
            "kind": kind,
            "description": description,
            "abstraction": abstraction,
            "abstraction_params": abstraction_params,
            "action_space": action_space,
            "initiation": initiation,
            "termination": termination,
            "tags": tags,
            "metadata": metadata,
        }
        return self._insert_option(name, fields, weights=weights, lineage=lineage)

    def _insert_option(
        self,
        name: str,
        fields: Mapping[str, Any],
        *,
        weights: Mapping[str, np.ndarray] | None = None,
        encoded_weights: tuple[bytes, str, dict] | None = None,
        lineage: dict | None = None,
        version: int | None = None,
        resolve_parents: bool = True,
    ) -> OptionRecord:
        """The one insert of an option version (``add`` and ``import_``): validate, then write.

        ``fields`` holds ``env``, ``kind`` and any of :data:`_FIELD_DEFAULTS` (the rest take their
        defaults). ``import_`` passes the export's ``encoded_weights`` (already verified), its
        ``version`` (kept when newer than every version here) and ``resolve_parents=False``
        (parents are kept as written).
        """
        if self.readonly:
            raise ReadOnlyError(f"library {self.path} is open read-only; writes are not allowed")
        f = {**_FIELD_DEFAULTS, **fields}
        env, kind, description, abstraction = (
            f["env"],
            f["kind"],
            f["description"],
            f["abstraction"],
        )
        check_name(name)
        _check_str("env", env, _IDENT_RE)
        if fold(env) != env:  # commands fold --env: a "CraftWorld" option no command could reach
            raise InvalidInputError(
                f"env {env!r} is not written as commands read it: write {fold(env)!r}"
            )
        if kind not in OPTION_KINDS:
            raise InvalidInputError(
                f"unknown option kind {kind!r} (one of {', '.join(OPTION_KINDS)})"
            )
        if not isinstance(description, str):
            raise InvalidInputError(f"description of {name} must be a string")
        check_text(f"description of {name}", description)
        _check_str("abstraction", abstraction, _IDENT_RE)
        cols = {c: _dumps(f"{c} of {name}", f[c]) for c in _JSON_FIELDS}
        # checked as stored (JSON), so numpy scalars and tuples read as what comes back
        check_action_space(f"action_space of {name}", json.loads(cols["action_space"]))
        for c in ("initiation", "termination"):
            check_condition(f"{c} of {name}", json.loads(cols[c]))
        tag_list = _tags(f["tags"])
        blob = encoded_weights
        if weights is not None:
            blob = _tensors.encode(weights, what=f"weights of {name}")
        lin = self._check_lineage(name, lineage)
        created_at = _now()
        with self.transaction():
            conn = self.conn
            latest, env_min = conn.execute(
                "SELECT MAX(version), MIN(env) FROM options WHERE name = ?", (name,)
            ).fetchone()
            if latest is not None and env_min != env:
                raise InvalidInputError(
                    f"option {name!r} belongs to env {env_min!r}; cannot add a version for {env!r}"
                )
            if version is None or (latest is not None and version <= latest):
                version = (latest or 0) + 1
            if version > INT64_MAX:  # an imported version at the very top leaves no next one
                raise InvalidInputError(
                    f"option {name!r} is at version {latest}, the largest a library holds: "
                    "add this one under a new name"
                )
            if resolve_parents:
                lin["parents"] = [r for _, r, _ in self._resolve_ids(lin["parents"])]
            if lin["run_id"] is not None:
                self._check_run(lin["run_id"])
            option_id = conn.execute(
                "INSERT INTO options (name, version, env, kind, description, abstraction, "
                "abstraction_params, action_space, initiation, termination, tags, metadata, "
                "created_at) VALUES (:name, :version, :env, :kind, :description, :abstraction, "
                ":abstraction_params, :action_space, :initiation, :termination, :tags, "
                ":metadata, :created_at)",
                {
                    "name": name,
                    "version": version,
                    "env": env,
                    "kind": kind,
                    "description": description,
                    "abstraction": abstraction,
                    **cols,
                    "tags": json.dumps(tag_list),
                    "created_at": created_at,
                },
            ).lastrowid
            if blob is not None:
                self._insert_weights(option_id, blob)
            self._insert_lineage(option_id, lin)
            self._move_alias(name, "latest", option_id, created_at)
        return OptionRecord(
            id=option_id,
            name=name,
            version=version,
            env=env,
            kind=kind,
            description=description,
            abstraction=abstraction,
            abstraction_params=json.loads(cols["abstraction_params"]),
            action_space=json.loads(cols["action_space"]),
            initiation=json.loads(cols["initiation"]),
            termination=json.loads(cols["termination"]),
            tags=tuple(tag_list),
            metadata=json.loads(cols["metadata"]),
            created_at=created_at,
        )

    def _move_alias(self, name: str, alias: str, option_id: int, when: str) -> None:
        self.conn.execute(
            "INSERT INTO aliases (name, alias, option_id, updated_at) VALUES (?, ?, ?, ?) "
            "ON CONFLICT (name, alias) DO UPDATE SET option_id = excluded.option_id, "
            "updated_at = excluded.updated_at",
            (name, alias, option_id, when),
        )

    def get(self, ref: str) -> OptionRecord:
        """The option a ref names (``name``, ``name@3``, ``name@alias``).

        Raises :class:`NotFoundError` for an unknown option/version/alias and
        :class:`InvalidInputError` for a malformed ref.
        """
        return _record(self._row(ref))

    def exists(self, ref: str) -> bool:
        """True if ``ref`` names an option of this library."""
        try:
            self._row(ref)
        except NotFoundError:
            return False
        return True

    def find(
        self,
        env: str | None = None,
        kind: str | None = None,
        tag: str | None = None,
        all_versions: bool = False,
        name: str | None = None,
        include_retired: bool = False,
    ) -> list[OptionRecord]:
        """Options matching all given filters, ordered by name (then version).

        By default one record per name: the version its ``latest`` alias points at. Retired
        versions (``optlib.library.retirement``) are left out unless ``include_retired``.
        """
        if kind is not None and kind not in OPTION_KINDS:
            raise InvalidInputError(
                f"unknown option kind {kind!r} (one of {', '.join(OPTION_KINDS)})"
            )
        where, params = [], []
        if not all_versions:
            where.append("o.id IN (SELECT option_id FROM aliases WHERE alias = 'latest')")
        if not include_retired:
            where.append("o.id NOT IN (SELECT option_id FROM option_retirements)")
        for col, value in (("env", env), ("kind", kind), ("name", name)):
            if value is not None:
                where.append(f"o.{col} = ?")
                params.append(value)
        if tag is not None:
            where.append("EXISTS (SELECT 1 FROM json_each(o.tags) WHERE value = ?)")
            params.append(tag)
        cols = ", ".join(f"o.{c} AS {c}" for c in (c.strip() for c in _OPTION_COLS.split(",")))
        sql = f"SELECT {cols} FROM options o"
        if where:
            sql += " WHERE " + " AND ".join(where)
        sql += " ORDER BY o.name, o.version"
        return [_record(r) for r in named_rows(self.conn, sql, params)]

    def versions(self, name: str) -> list[OptionRecord]:
        """Every version of ``name``, oldest first (NotFoundError if none)."""
        check_name(name)
        out = self.find(name=name, all_versions=True, include_retired=True)
        if not out:
            raise self._unknown(name)
        return out

    def _unknown(self, name: str) -> NotFoundError:
        """No option is called ``name``; the names it begins (``make_plank_1`` and
        ``make_plank_2``, where an annex split into two) are the likely meaning."""
        like = name.replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_")
        near = [
            r[0]
            for r in self.conn.execute(
                "SELECT DISTINCT name FROM options WHERE name LIKE ? ESCAPE '\\' "
                "ORDER BY name LIMIT 4",
                (like + "\\_%",),
            )
        ]
        hint = f"; did you mean {', '.join(near)}?" if near else ""
        return NotFoundError(
            f"unknown option {name!r} (no option of that name in {self.path}{hint})"
        )

    def aliases(self, ref: str | None = None) -> list[dict[str, Any]]:
        """Aliases (of the option ``ref`` names, or all): ``{name, alias, ref, updated_at}``."""
        sql = (
            "SELECT a.name AS name, a.alias AS alias, o.version AS version, "
            "a.updated_at AS updated_at FROM aliases a JOIN options o ON o.id = a.option_id"
        )
        params: tuple = ()
        if ref is not None:
            sql += " WHERE a.option_id = ?"
            params = (self._row(ref)["id"],)
        sql += " ORDER BY a.name, a.alias"
        return [
            {
                "name": r["name"],
                "alias": r["alias"],
                "ref": f"{r['name']}@{r['version']}",
                "updated_at": r["updated_at"],
            }
            for r in named_rows(self.conn, sql, params)
        ]

    def set_alias(self, ref: str, alias: str) -> None:
        """Point ``name@alias`` at the version ``ref`` names (creating or moving the alias);
        ``latest`` is the store's own (:data:`~optlib.library.records.MANAGED_ALIASES`)."""
        check_settable_alias(alias)
        with self.transaction():
            row = self._row(ref)
            self._move_alias(row["name"], alias, row["id"], _now())

    def count(self) -> int:
        """Number of option versions stored."""
        return self.conn.execute("SELECT COUNT(*) FROM options").fetchone()[0]
