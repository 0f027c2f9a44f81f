"""Retrieval indexes and their keys: one float32 vector per option and index, and the index's
query-network weights, config and metrics.

:class:`KeysMixin` is mixed into :class:`~optlib.library.store.OptionLibrary` (it uses the
library's ``conn`` and ``transaction()``, the options mixin's ``_resolve_ids`` and the runs
mixin's ``_check_run``).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from optlib.core.errors import IntegrityError, InvalidInputError, NotFoundError
from optlib.library import tensors as _tensors
from optlib.library.connection import named_rows
from optlib.library.records import (
    _IDENT_RE,
    _check_int,
    _check_str,
    _dumps,
    _key_vector,
    _loads,
    _now,
    parse_ref,
)


class KeysMixin:
    """The indexes and keys of an :class:`OptionLibrary`."""

    def set_keys(self, index: str, keys: Mapping[str, np.ndarray]) -> None:
        """Store (replace) the keys of options in ``index``: ref -> 1-D vector, all one dim.

        The dim must match the index's once it has one. The index row is created if new.
        """
        _check_str("index name", index, _IDENT_RE)
        if not isinstance(keys, Mapping):
            raise InvalidInputError(f"keys for index {index!r} must be a mapping ref -> vector")
        if not keys:
            return
        vectors: list[np.ndarray] = []
        dim = None
        for ref, vec in keys.items():
            parse_ref(ref)
            arr = _key_vector(index, ref, vec)
            if dim is None:
                dim = arr.size
            elif arr.size != dim:
                raise InvalidInputError(
                    f"key of {ref} for index {index!r} has dim {arr.size}, the others have {dim}"
                )
            vectors.append(arr)
        with self.transaction():
            conn = self.conn
            have = conn.execute("SELECT dim FROM indexes WHERE name = ?", (index,)).fetchone()
            if have is not None and have[0] != dim:
                raise InvalidInputError(
                    f"keys for index {index!r} have dim {dim}, but the index has dim {have[0]}"
                )
            resolved = self._resolve_ids(list(keys))
            now = _now()
            if have is None:
                envs = {e for _, _, e in resolved}
                conn.execute(
                    "INSERT INTO indexes (name, env, dim, created_at, updated_at) "
                    "VALUES (?, ?, ?, ?, ?)",
                    (index, envs.pop() if len(envs) == 1 else None, dim, now, now),
                )
            else:
                conn.execute("UPDATE indexes SET updated_at = ? WHERE name = ?", (now, index))
            conn.executemany(
                "INSERT INTO keys (index_name, option_id, dim, vector) VALUES (?, ?, ?, ?) "
                "ON CONFLICT (index_name, option_id) DO UPDATE SET dim = excluded.dim, "
                "vector = excluded.vector",
                (
                    (index, oid, dim, v.tobytes())
                    for (oid, _, _), v in zip(resolved, vectors, strict=True)
                ),
            )

    def _index_dim(self, index: str) -> int:
        _check_str("index name", index, _IDENT_RE)
        row = self.conn.execute("SELECT dim FROM indexes WHERE name = ?", (index,)).fetchone()
        if row is None:
            known = [r[0] for r in self.conn.execute("SELECT name FROM indexes ORDER BY name")]
            raise NotFoundError(
                f"unknown index {index!r} (known: {', '.join(known) if known else 'none'})"
            )
        return row[0]

    _KEYS_ROWS = (
        "SELECT o.name || '@' || o.version AS ref, k.vector AS vector FROM keys k "
        "JOIN options o ON o.id = k.option_id WHERE k.index_name = ? ORDER BY k.option_id"
    )
    # Above this many bytes, fetch row by row (SQLite's string limit is 1e9 bytes).
    _KEYS_CONCAT_LIMIT = 256 * 2**20

    def keys(self, index: str) -> tuple[list[str], np.ndarray]:
        """All keys of ``index``: ``(refs "name@v", float32 matrix [n, dim])``, by option id."""
        dim = self._index_dim(index)
        conn = self.conn
        # One consistent read of the count and the rows, even while another process writes.
        own = not conn.in_transaction  # inside lib.transaction() the outer one is consistent
        if own:
            conn.execute("BEGIN")
        try:
            n = conn.execute("SELECT COUNT(*) FROM keys WHERE index_name = ?", (index,)).fetchone()[
                0
            ]
            if n == 0:
                return [], np.zeros((0, dim), dtype=np.float32)
            if n * dim * 4 <= self._KEYS_CONCAT_LIMIT:
                # Concatenate in SQLite: one row back instead of n Python tuples (about 1.5x
                # faster for 100k keys). Both aggregates read the same rows in the same order,
                # so ref i always belongs to vector i.
                joined, blob = conn.execute(
                    "SELECT group_concat(ref, char(10)), CAST(group_concat(vector, '') AS BLOB) "
                    f"FROM ({self._KEYS_ROWS})",
                    (index,),
                ).fetchone()
                refs = joined.split("\n")
                buf = bytearray(blob)  # writable, so callers may normalise in place
            else:
                rows = named_rows(conn, self._KEYS_ROWS, (index,)).fetchall()
                refs = [r["ref"] for r in rows]
                buf = bytearray().join([r["vector"] for r in rows])
        finally:
            if own:
                conn.execute("COMMIT")
        if len(refs) != n or len(buf) != n * dim * 4:
            raise IntegrityError(
                f"keys of index {index!r} are inconsistent ({n} rows, {len(buf)} bytes)"
            )
        return refs, np.frombuffer(buf, dtype="<f4").reshape(n, dim)

    def _unfinite_keys(self) -> list[str]:
        """One line per stored key vector holding NaN or inf (``verify``): a key is scored
        against every query, so one such value makes every retrieval of its index fail."""
        rows = self.conn.execute(
            "SELECT quote(k.index_name), o.name || '@' || o.version, CAST(k.vector AS BLOB) "
            "FROM keys k JOIN options o ON o.id = k.option_id ORDER BY k.index_name, o.id"
        ).fetchall()
        return [
            f"key of {ref} in index {index} holds NaN or inf"
            for index, ref, vec in rows
            if not np.isfinite(np.frombuffer(vec, dtype=np.float32)).all()
        ]

    def delete_keys(self, index: str, refs: Sequence[str]) -> int:
        """Remove the keys of ``refs`` from ``index``; returns how many were removed."""
        self._index_dim(index)
        with self.transaction():
            ids = [oid for oid, _, _ in self._resolve_ids(list(refs))]
            cur = self.conn.executemany(
                "DELETE FROM keys WHERE index_name = ? AND option_id = ?", ((index, i) for i in ids)
            )
            return cur.rowcount

    def save_index(
        self,
        index: str,
        *,
        env: str,
        dim: int,
        weights: Mapping[str, np.ndarray],
        config: dict,
        metrics: dict | None = None,
        run_id: int | None = None,
    ) -> None:
        """Store (replace) the query-network weights, config and metrics of ``index``."""
        _check_str("index name", index, _IDENT_RE)
        _check_str("env", env, _IDENT_RE)
        dim = _check_int(f"dim of index {index!r}", dim, minimum=1)
        if dim is None:
            raise InvalidInputError(f"dim of index {index!r} is required")
        config_s = _dumps(f"config of index {index!r}", config)
        metrics_s = _dumps(f"metrics of index {index!r}", metrics)
        run_id = _check_int(f"run_id of index {index!r}", run_id)
        data, sha, manifest = _tensors.encode(weights, what=f"weights of index {index!r}")
        with self.transaction():
            conn = self.conn
            have = conn.execute("SELECT dim FROM indexes WHERE name = ?", (index,)).fetchone()
            if have is not None and have[0] != dim:
                n = conn.execute(
                    "SELECT COUNT(*) FROM keys WHERE index_name = ?", (index,)
                ).fetchone()[0]
                if n:
                    raise InvalidInputError(
                        f"index {index!r} has {n} keys of dim {have[0]}; cannot save it with dim {dim}"
                    )
            if run_id is not None:
                self._check_run(run_id)
            now = _now()
            conn.execute(
                "INSERT INTO indexes (name, env, dim, config, metrics, run_id, tensors, nbytes, "
                "sha256, data, created_at, updated_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?) "
                "ON CONFLICT (name) DO UPDATE SET env = excluded.env, dim = excluded.dim, "
                "config = excluded.config, metrics = excluded.metrics, run_id = excluded.run_id, "
                "tensors = excluded.tensors, nbytes = excluded.nbytes, sha256 = excluded.sha256, "
                "data = excluded.data, updated_at = excluded.updated_at",
                (
                    index,
                    env,
                    dim,
                    config_s,
                    metrics_s,
                    run_id,
                    json.dumps(manifest),
                    len(data),
                    sha,
                    data,
                    now,
                    now,
                ),
            )

    _INDEX_META = "name, env, dim, config, metrics, run_id, created_at, updated_at, tensors"

    @staticmethod
    def _index_meta(row: Mapping[str, Any], n_keys: int) -> dict[str, Any]:
        """An ``indexes`` row (columns ``_INDEX_META``, read by name) as its metadata dict."""
        return {
            "name": row["name"],
            "env": row["env"],
            "dim": row["dim"],
            "config": json.loads(row["config"]),
            "metrics": json.loads(row["metrics"]),
            "run_id": row["run_id"],
            "created_at": row["created_at"],
            "updated_at": row["updated_at"],
            "has_weights": row["tensors"] is not None,
            "n_keys": n_keys,
        }

    def load_index(self, index: str) -> tuple[dict, dict[str, np.ndarray]]:
        """``(meta, weights)`` of an index; meta has name, env, dim, config, metrics, run_id, n_keys.

        ``weights`` is empty for an index that only has keys so far.
        """
        self._index_dim(index)
        row = named_rows(
            self.conn,
            f"SELECT {self._INDEX_META}, sha256, CAST(data AS BLOB) AS data FROM indexes "
            "WHERE name = ?",
            (index,),
        ).fetchone()
        n = self.conn.execute(
            "SELECT COUNT(*) FROM keys WHERE index_name = ?", (index,)
        ).fetchone()[0]
        meta = self._index_meta(row, n)
        if row["tensors"] is None:
            return meta, {}
        return meta, _tensors.decode(
            row["data"],
            row["sha256"],
            _loads(f"weights manifest of index {index!r}", row["tensors"]),
            what=f"weights of index {index!r}",
        )

    def indexes(self) -> list[dict]:
        """Metadata of every index (as :meth:`load_index` returns it, without weights)."""
        counts = dict(
            self.conn.execute(
                "SELECT index_name, COUNT(*) FROM keys GROUP BY index_name"
            ).fetchall()
        )
        rows = named_rows(self.conn, f"SELECT {self._INDEX_META} FROM indexes ORDER BY name")
        return [self._index_meta(r, counts.get(r["name"], 0)) for r in rows.fetchall()]
