"""The library's SQLite schema, as sqlite-utils migrations.

Each migration runs once per file, inside the transaction that records it in the ``migrations``
table; ``PRAGMA user_version`` holds :data:`SCHEMA_VERSION` once all have run. A file whose
``user_version`` is higher, or that records a migration this code does not know, was written by
a newer optlib and is refused (:class:`~optlib.library.errors.SchemaVersionError`).

JSON columns are TEXT holding JSON, so that any SQLite tool (and ``json_extract``) can read them.
Every table and column is documented in ``docs/library.md``; a test keeps the two in step.
"""

from __future__ import annotations

from sqlite_utils import Database
from sqlite_utils.migrations import Migrations

APPLICATION_ID = 0x4F50544C  # "OPTL": marks a file as an optlib library (PRAGMA application_id)
OPTION_KINDS = ("teleport", "scripted", "neural")
RUN_STATUSES = ("pending", "running", "finished", "failed", "killed")
ROLE_SOURCES = ("declared", "behaviour", "keys")
"""Where a recorded role comes from: a person or caller (``declared``), a behaviour check
(``behaviour``: the option was run and makes the same change as another), or the retrieval
index (``keys``: its affinities coincide with another option's on the index's instances)."""


class _LibraryMigrations(Migrations):
    # A readable table name; sqlite-utils' default is ``_sqlite_migrations``.
    migrations_table = "migrations"


migrations = _LibraryMigrations("optlib.library")


@migrations(name="0001_options")
def _m0001_options(db: Database) -> None:
    kinds = ", ".join(f"'{k}'" for k in OPTION_KINDS)
    statuses = ", ".join(f"'{s}'" for s in RUN_STATUSES)
    db.executescript(
        f"""
        CREATE TABLE options (
            id INTEGER PRIMARY KEY,
            name TEXT NOT NULL,
            version INTEGER NOT NULL CHECK (version >= 1),
            env TEXT NOT NULL,
            kind TEXT NOT NULL CHECK (kind IN ({kinds})),
            description TEXT NOT NULL DEFAULT '',
            abstraction TEXT NOT NULL DEFAULT 'none',
            abstraction_params TEXT NOT NULL DEFAULT '{{}}',
            action_space TEXT NOT NULL DEFAULT '{{}}',
            initiation TEXT NOT NULL DEFAULT '{{}}',
            termination TEXT NOT NULL DEFAULT '{{}}',
            tags TEXT NOT NULL DEFAULT '[]',
            metadata TEXT NOT NULL DEFAULT '{{}}',
            created_at TEXT NOT NULL,
            UNIQUE (name, version)
        );
        CREATE INDEX options_env_kind ON options (env, kind);
        CREATE TRIGGER options_immutable BEFORE UPDATE ON options
        BEGIN SELECT RAISE(ABORT, 'option versions are immutable'); END;

        CREATE TABLE aliases (
            name TEXT NOT NULL,
            alias TEXT NOT NULL,
            option_id INTEGER NOT NULL REFERENCES options (id),
            updated_at TEXT NOT NULL,
            PRIMARY KEY (name, alias)
        );
        CREATE INDEX aliases_option ON aliases (option_id);

        CREATE TABLE weights (
            option_id INTEGER PRIMARY KEY REFERENCES options (id),
            format TEXT NOT NULL DEFAULT 'safetensors',
            tensors TEXT NOT NULL,
            nbytes INTEGER NOT NULL,
            sha256 TEXT NOT NULL,
            data BLOB NOT NULL
        );
        CREATE TRIGGER weights_immutable BEFORE UPDATE ON weights
        BEGIN SELECT RAISE(ABORT, 'option weights are immutable'); END;

        CREATE TABLE tasks (
            id INTEGER PRIMARY KEY,
            env TEXT NOT NULL,
            name TEXT NOT NULL,
            spec TEXT NOT NULL DEFAULT '{{}}',
            created_at TEXT NOT NULL,
            UNIQUE (env, name)
        );

        CREATE TABLE runs (
            id INTEGER PRIMARY KEY,
            kind TEXT NOT NULL,
            env TEXT NOT NULL,
            task TEXT,
            task_id INTEGER REFERENCES tasks (id),
            config TEXT NOT NULL DEFAULT '{{}}',
            metrics TEXT NOT NULL DEFAULT '{{}}',
            seed INTEGER,
            status TEXT NOT NULL CHECK (status IN ({statuses})),
            code_version TEXT NOT NULL,
            created_at TEXT NOT NULL,
            updated_at TEXT NOT NULL
        );
        CREATE INDEX runs_kind_env ON runs (kind, env);

        CREATE TABLE lineage (
            option_id INTEGER PRIMARY KEY REFERENCES options (id),
            parents TEXT NOT NULL DEFAULT '[]',
            task TEXT,
            run_id INTEGER REFERENCES runs (id),
            seed INTEGER,
            steps INTEGER,
            code_version TEXT NOT NULL,
            extra TEXT NOT NULL DEFAULT '{{}}'
        );
        CREATE TRIGGER lineage_immutable BEFORE UPDATE ON lineage
        BEGIN SELECT RAISE(ABORT, 'option lineage is immutable'); END;
        """
    )


@migrations(name="0002_keys_indexes_artifacts")
def _m0002_keys_indexes_artifacts(db: Database) -> None:
    db.executescript(
        """
        CREATE TABLE indexes (
            name TEXT PRIMARY KEY,
            env TEXT,
            dim INTEGER NOT NULL CHECK (dim >= 1),
            config TEXT NOT NULL DEFAULT '{}',
            metrics TEXT NOT NULL DEFAULT '{}',
            run_id INTEGER REFERENCES runs (id),
            tensors TEXT,
            nbytes INTEGER,
            sha256 TEXT,
            data BLOB,
            created_at TEXT NOT NULL,
            updated_at TEXT NOT NULL
        );

        CREATE TABLE keys (
            index_name TEXT NOT NULL REFERENCES indexes (name),
            option_id INTEGER NOT NULL REFERENCES options (id),
            dim INTEGER NOT NULL,
            vector BLOB NOT NULL CHECK (length(vector) = 4 * dim),
            PRIMARY KEY (index_name, option_id)
        );

        CREATE TABLE run_artifacts (
            run_id INTEGER NOT NULL REFERENCES runs (id),
            name TEXT NOT NULL,
            format TEXT NOT NULL DEFAULT 'safetensors',
            tensors TEXT NOT NULL,
            nbytes INTEGER NOT NULL,
            sha256 TEXT NOT NULL,
            data BLOB NOT NULL,
            created_at TEXT NOT NULL,
            PRIMARY KEY (run_id, name)
        );
        """
    )


@migrations(name="0003_compact_artifacts")
def _m0003_compact_artifacts(db: Database) -> None:
    """No table changes. From this version a run artifact's tensor may be stored bit-packed
    (0/1 values) or as uint8 (whole numbers 0..255), named by an ``encoding`` key of its
    manifest entry (``optlib.library.tensors``). An older optlib would misread such a blob,
    so the version moves and an older optlib refuses the file as newer."""
    db.execute("SELECT 1")


@migrations(name="0004_roles_evaluations")
def _m0004_roles_evaluations(db: Database) -> None:
    """What an option does and how reliable it is, for retrieval's one option per role.

    ``option_roles``: an option version's recorded role (options of one role do the same
    thing; without a row an option's role is that of another version of its name that has
    one, else its name). ``option_evaluations``: recorded evaluation successes, append-only.
    Options are unchanged, so a file of schema 3 reads the same after the migration (``IF NOT
    EXISTS``: a file whose record of this migration was lost is brought back to it)."""
    sources = ", ".join(f"'{s}'" for s in ROLE_SOURCES)
    db.executescript(
        f"""
        CREATE TABLE IF NOT EXISTS option_roles (
            option_id INTEGER PRIMARY KEY REFERENCES options (id),
            role TEXT NOT NULL,
            source TEXT NOT NULL CHECK (source IN ({sources})),
            evidence TEXT NOT NULL DEFAULT '{{}}',
            updated_at TEXT NOT NULL
        );
        CREATE INDEX IF NOT EXISTS option_roles_role ON option_roles (role);

        CREATE TABLE IF NOT EXISTS option_evaluations (
            id INTEGER PRIMARY KEY,
            option_id INTEGER NOT NULL REFERENCES options (id),
            success REAL NOT NULL CHECK (success >= 0.0 AND success <= 1.0),
            episodes INTEGER CHECK (episodes IS NULL OR episodes >= 0),
            source TEXT NOT NULL DEFAULT '',
            run_id INTEGER REFERENCES runs (id),
            created_at TEXT NOT NULL
        );
        CREATE INDEX IF NOT EXISTS option_evaluations_option ON option_evaluations (option_id);
        CREATE TRIGGER IF NOT EXISTS option_evaluations_immutable BEFORE UPDATE ON option_evaluations
        BEGIN SELECT RAISE(ABORT, 'option evaluations are immutable'); END;
        """
    )


@migrations(name="0005_retirements")
def _m0005_retirements(db: Database) -> None:
    """Options taken out of service (``optlib retire``), without deleting anything.

    ``option_retirements``: one row per retired option version, with why and when; removing the
    row puts it back in service. Retrieval, index fits, streams and the default listings skip a
    retired version; its record, weights, lineage and runs stay. Nothing else changes, so a file
    of schema 4 reads the same after the migration."""
    db.executescript(
        """
        CREATE TABLE IF NOT EXISTS option_retirements (
            option_id INTEGER PRIMARY KEY REFERENCES options (id),
            reason TEXT NOT NULL DEFAULT '',
            retired_at TEXT NOT NULL
        );
        """
    )


MIGRATION_NAMES: tuple[str, ...] = tuple(m.name for m in migrations._migrations)
SCHEMA_VERSION = len(MIGRATION_NAMES)
"""The schema version this code writes (``PRAGMA user_version``); one per migration."""
