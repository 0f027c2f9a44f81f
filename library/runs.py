"""Runs (training, index fitting, annexation, stream steps) and their named tensor artifacts.

:class:`RunsMixin` is mixed into :class:`~optlib.library.store.OptionLibrary` (it uses the
library's ``conn``, ``path`` and ``transaction()``). The ``tasks`` table stays in the schema:
a run's ``task_id`` is filled in when a task of that name is registered there.
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from optlib.core.errors import InvalidInputError, NotFoundError
from optlib.core.version import code_version
from optlib.library import tensors as _tensors
from optlib.library.connection import named_rows
from optlib.library.records import (
    _IDENT_RE,
    RunRecord,
    _check_int,
    _check_str,
    _dumps,
    _loads,
    _now,
)
from optlib.library.schema import RUN_STATUSES


class RunsMixin:
    """The runs and run artifacts of an :class:`OptionLibrary`."""

    def _check_run(self, run_id: int) -> None:
        if self.conn.execute("SELECT 1 FROM runs WHERE id = ?", (run_id,)).fetchone() is None:
            raise NotFoundError(f"unknown run {run_id} (no such run in {self.path})")

    def _encode_artifacts(self, artifacts: Mapping[str, Mapping[str, np.ndarray]] | None) -> list:
        if artifacts is None:
            return []
        if not isinstance(artifacts, Mapping):
            raise InvalidInputError("artifacts must be a mapping name -> {tensor name: array}")
        out = []
        for name, tensors in artifacts.items():
            _check_str("artifact name", name, _IDENT_RE)
            out.append((name, *_tensors.encode(tensors, what=f"artifact {name!r}", compact=True)))
        return out

    def _insert_artifacts(self, run_id: int, encoded: list) -> None:
        now = _now()
        self.conn.executemany(
            "INSERT INTO run_artifacts (run_id, name, format, tensors, nbytes, sha256, data, "
            "created_at) VALUES (?, ?, 'safetensors', ?, ?, ?, ?, ?) "
            "ON CONFLICT (run_id, name) DO UPDATE SET tensors = excluded.tensors, "
            "nbytes = excluded.nbytes, sha256 = excluded.sha256, data = excluded.data, "
            "created_at = excluded.created_at",
            [(run_id, n, json.dumps(m), len(d), s, d, now) for n, d, s, m in encoded],
        )

    def add_run(
        self,
        *,
        kind: str,
        env: str,
        task: str | None,
        config: dict,
        metrics: dict | None = None,
        seed: int | None = None,
        status: str = "finished",
        artifacts: Mapping[str, Mapping[str, np.ndarray]] | None = None,
    ) -> int:
        """Record a run (and its named tensor artifacts) in one transaction; returns its id."""
        _check_str("run kind", kind, _IDENT_RE)
        _check_str("env", env, _IDENT_RE)
        if task is not None:
            _check_str("task", task)
        config_s = _dumps("run config", config)
        metrics_s = _dumps("run metrics", metrics)
        seed = _check_int("run seed", seed)
        if status not in RUN_STATUSES:
            raise InvalidInputError(
                f"unknown run status {status!r} (one of {', '.join(RUN_STATUSES)})"
            )
        encoded = self._encode_artifacts(artifacts)
        now = _now()
        with self.transaction():
            conn = self.conn
            task_row = None
            if task is not None:
                task_row = conn.execute(
                    "SELECT id FROM tasks WHERE env = ? AND name = ?", (env, task)
                ).fetchone()
            run_id = conn.execute(
                "INSERT INTO runs (kind, env, task, task_id, config, metrics, seed, status, "
                "code_version, created_at, updated_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    kind,
                    env,
                    task,
                    task_row[0] if task_row else None,
                    config_s,
                    metrics_s,
                    seed,
                    status,
                    code_version(),
                    now,
                    now,
                ),
            ).lastrowid
            self._insert_artifacts(run_id, encoded)
        return run_id

    def update_run(
        self, run_id: int, *, metrics: dict | None = None, status: str | None = None
    ) -> None:
        """Merge ``metrics`` into the run's metrics (new keys win) and/or set its status."""
        run_id = _check_int("run id", run_id)
        if metrics is not None:
            _dumps("run metrics", metrics)
        if status is not None and status not in RUN_STATUSES:
            raise InvalidInputError(
                f"unknown run status {status!r} (one of {', '.join(RUN_STATUSES)})"
            )
        with self.transaction():
            self._check_run(run_id)
            if metrics is not None:
                old = json.loads(
                    self.conn.execute(
                        "SELECT metrics FROM runs WHERE id = ?", (run_id,)
                    ).fetchone()[0]
                )
                old.update(json.loads(_dumps("run metrics", metrics)))
                self.conn.execute(
                    "UPDATE runs SET metrics = ? WHERE id = ?", (json.dumps(old), run_id)
                )
            if status is not None:
                self.conn.execute("UPDATE runs SET status = ? WHERE id = ?", (status, run_id))
            self.conn.execute("UPDATE runs SET updated_at = ? WHERE id = ?", (_now(), run_id))

    def add_run_artifacts(
        self, run_id: int, artifacts: Mapping[str, Mapping[str, np.ndarray]]
    ) -> None:
        """Store (replace) named tensor artifacts of an existing run."""
        run_id = _check_int("run id", run_id)
        encoded = self._encode_artifacts(artifacts)
        with self.transaction():
            self._check_run(run_id)
            self._insert_artifacts(run_id, encoded)

    _RUN_COLS = (
        "id, kind, env, task, config, metrics, seed, status, created_at, updated_at, code_version"
    )

    def _run_records(self, rows: list[sqlite3.Row]) -> list[RunRecord]:
        """``runs`` rows (columns ``_RUN_COLS``, read by name) as records with their artifacts."""
        arts: dict[int, list[str]] = {}
        if rows:
            ids = [r["id"] for r in rows]
            marks = ",".join("?" * len(ids)) if len(ids) < 900 else None
            sql = "SELECT run_id, name FROM run_artifacts"
            params: Sequence[Any] = ()
            if marks:
                sql, params = sql + f" WHERE run_id IN ({marks})", ids
            for a in named_rows(self.conn, sql + " ORDER BY run_id, name", params):
                arts.setdefault(a["run_id"], []).append(a["name"])
        return [
            RunRecord(
                id=r["id"],
                kind=r["kind"],
                env=r["env"],
                task=r["task"],
                config=json.loads(r["config"]),
                metrics=json.loads(r["metrics"]),
                seed=r["seed"],
                status=r["status"],
                created_at=r["created_at"],
                updated_at=r["updated_at"],
                code_version=r["code_version"],
                artifacts=tuple(arts.get(r["id"], ())),
            )
            for r in rows
        ]

    def get_run(self, run_id: int) -> RunRecord:
        """The run with this id (NotFoundError if unknown)."""
        run_id = _check_int("run id", run_id)
        rows = named_rows(
            self.conn, f"SELECT {self._RUN_COLS} FROM runs WHERE id = ?", (run_id,)
        ).fetchall()
        if not rows:
            raise NotFoundError(f"unknown run {run_id} (no such run in {self.path})")
        return self._run_records(rows)[0]

    def runs(self, kind: str | None = None, env: str | None = None) -> list[RunRecord]:
        """Runs matching the filters, oldest first."""
        where, params = [], []
        for col, value in (("kind", kind), ("env", env)):
            if value is not None:
                where.append(f"{col} = ?")
                params.append(value)
        sql = f"SELECT {self._RUN_COLS} FROM runs"
        if where:
            sql += " WHERE " + " AND ".join(where)
        return self._run_records(named_rows(self.conn, sql + " ORDER BY id", params).fetchall())

    def run_artifact(self, run_id: int, name: str) -> dict[str, np.ndarray]:
        """A run's named artifact, verified (NotFoundError / IntegrityError)."""
        run_id = _check_int("run id", run_id)
        self._check_run(run_id)
        row = named_rows(
            self.conn,
            "SELECT tensors, sha256, CAST(data AS BLOB) AS data FROM run_artifacts "
            "WHERE run_id = ? AND name = ?",
            (run_id, name),
        ).fetchone()
        if row is None:
            raise NotFoundError(f"run {run_id} has no artifact {name!r}")
        return _tensors.decode(
            row["data"],
            row["sha256"],
            _loads(f"manifest of artifact {name!r} of run {run_id}", row["tensors"]),
            what=f"artifact {name!r} of run {run_id}",
        )
