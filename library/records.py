"""The store's records (OptionRecord, RunRecord) and the validation of what goes into a library.

Pure functions over values: refs and names, JSON columns (written strictly, read back as an
:class:`IntegrityError` when hand-edited), integers in SQLite's range, tags and key vectors. No
connection is used here.
"""

from __future__ import annotations

import json
import operator
import os
import re
import sqlite3
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

import numpy as np

from optlib.core.errors import IntegrityError, InvalidInputError
from optlib.core.names import IDENT_RE, NAME_RE

_NAME_RE = NAME_RE
_ALIAS_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_.\-]{0,63}")
_IDENT_RE = IDENT_RE
_OPTION_COLS = (
    "id, name, version, env, kind, description, abstraction, abstraction_params, "
    "action_space, initiation, termination, tags, metadata, created_at"
)
"""The columns of an option row, in the order :func:`_record` names them."""
INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1
"""The range of an SQLite INTEGER: versions, ids, seeds and steps beyond it are refused."""


@dataclass(frozen=True)
class OptionRecord:
    """One immutable version of an option (a row of ``options``)."""

    id: int
    name: str
    version: int
    env: str
    kind: str
    description: str
    abstraction: str
    abstraction_params: dict
    action_space: dict
    initiation: dict
    termination: dict
    tags: tuple[str, ...]
    metadata: dict
    created_at: str

    def __hash__(self) -> int:  # the dict fields are unhashable; the version is the identity
        return hash((self.id, self.name, self.version))

    @property
    def ref(self) -> str:
        """The exact ref of this version, ``name@version``."""
        return f"{self.name}@{self.version}"

    def of_env(self, env: str, what: str) -> OptionRecord:
        """This record, if it is ``env``'s; else an InvalidInputError naming ``what`` asked for
        it (another family's option reads states that ``env`` does not have)."""
        if self.env != env:
            raise InvalidInputError(
                f"{what} {self.name!r} is a {self.env} option, not a {env} one "
                f"(see: optlib ls --env {env})"
            )
        return self

    def to_dict(self) -> dict[str, Any]:
        """The record as plain JSON-able data (with ``ref``)."""
        return {
            "ref": self.ref,
            "id": self.id,
            "name": self.name,
            "version": self.version,
            "env": self.env,
            "kind": self.kind,
            "description": self.description,
            "abstraction": self.abstraction,
            "abstraction_params": self.abstraction_params,
            "action_space": self.action_space,
            "initiation": self.initiation,
            "termination": self.termination,
            "tags": list(self.tags),
            "metadata": self.metadata,
            "created_at": self.created_at,
        }


@dataclass(frozen=True)
class RunRecord:
    """One run (training, index fitting, annexation, a stream step, ...), a row of ``runs``."""

    id: int
    kind: str
    env: str
    task: str | None
    config: dict
    metrics: dict
    seed: int | None
    status: str
    created_at: str
    updated_at: str = ""
    code_version: str = ""
    artifacts: tuple[str, ...] = field(default=())
    """Names of the run's stored artifacts (load one with ``OptionLibrary.run_artifact``)."""

    def __hash__(self) -> int:
        return hash(("run", self.id))

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "kind": self.kind,
            "env": self.env,
            "task": self.task,
            "config": self.config,
            "metrics": self.metrics,
            "seed": self.seed,
            "status": self.status,
            "created_at": self.created_at,
            "updated_at": self.updated_at,
            "code_version": self.code_version,
            "artifacts": list(self.artifacts),
        }


# -- validation helpers ------------------------------------------------------------------------
def _now() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (set, frozenset)):
        return sorted(obj)
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")


def _dumps(what: str, value: Any, *, mapping: bool = True) -> str:
    """Strict JSON text for a JSON column (no NaN, which SQLite's json functions reject; no
    lone surrogate, which is no Unicode text)."""
    if value is None:
        value = {} if mapping else []
    if mapping and not isinstance(value, Mapping):
        raise InvalidInputError(f"{what} must be a dict, got {type(value).__name__}")
    try:
        text = json.dumps(value, allow_nan=False, default=_json_default)
        if "\\ud" in text:  # a surrogate escape: a valid pair, or a lone one
            json.dumps(value, ensure_ascii=False, default=_json_default).encode("utf-8")
        return text
    except UnicodeEncodeError:
        raise InvalidInputError(f"{what} holds a lone surrogate, which is not text") from None
    except (TypeError, ValueError, RecursionError) as exc:
        raise InvalidInputError(f"{what} is not valid JSON data: {exc}") from None


def check_text(what: str, value: str) -> str:
    """``value`` if it is Unicode text that UTF-8 can store (no lone surrogate, as a file name
    or a shell argument of bytes that no encoding reads leaves behind)."""
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:
        raise InvalidInputError(f"{what} holds a lone surrogate, which is not text") from None
    return value


def _check_str(what: str, value: Any, regex: re.Pattern | None = None) -> str:
    if not isinstance(value, str) or not value:
        raise InvalidInputError(f"{what} must be a non-empty string, got {value!r}")
    if regex is not None and not regex.fullmatch(value):
        raise InvalidInputError(
            f"invalid {what} {value!r} (letters, digits and _ . - + : / ; no spaces or '@')"
        )
    return value


def check_name(name: Any) -> str:
    """Validate an option name (``[A-Za-z0-9][A-Za-z0-9_.+:/-]*``, at most 128 characters)."""
    return _check_str("option name", name, _NAME_RE)


def _check_alias(alias: Any) -> str:
    if not isinstance(alias, str) or not _ALIAS_RE.fullmatch(alias):
        raise InvalidInputError(
            f"invalid alias {alias!r} (a letter or _ first, then letters, digits, _ . -)"
        )
    return alias


MANAGED_ALIASES = frozenset({"latest"})
"""Aliases the store moves itself (``latest``: the newest version, moved by every add)."""


def check_settable_alias(alias: Any) -> str:
    """An alias a caller may point: well-formed and not one of :data:`MANAGED_ALIASES` (set by
    hand, ``latest`` would stop naming the newest version until the next add)."""
    _check_alias(alias)
    if alias in MANAGED_ALIASES:
        raise InvalidInputError(
            f"alias {alias!r} is managed by optlib (it always names the newest version); "
            "choose another alias, e.g. stable"
        )
    return alias


# Gymnasium's spaces an option may act in: the keys each requires, then those it may carry.
_SPACES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "discrete": (("n",), ("start",)),
    "box": (("shape",), ("low", "high", "dtype")),
    "multidiscrete": (("nvec",), ("dtype", "start")),
    "multibinary": (("n",), ()),
}


def _ints(what: str, value: Any, minimum: int, *, listed: bool) -> None:
    values = value if listed and isinstance(value, list) else [value]
    if (listed and not isinstance(value, list)) or not all(
        isinstance(v, int) and not isinstance(v, bool) and minimum <= v <= INT64_MAX for v in values
    ):
        kind = "a list of integers" if listed else "an integer"
        raise InvalidInputError(f"{what} must be {kind} >= {minimum}, got {_short(value)}")


def check_action_space(what: str, space: Any) -> None:
    """An action space spec: ``{}`` (unspecified) or a Gymnasium space by ``type`` (any case)
    with the keys it needs: Discrete ``n``, Box ``shape``, MultiDiscrete ``nvec``,
    MultiBinary ``n``. Anything else (a Box without a shape, a stray key) is refused."""
    if not space:
        return
    kind = space.get("type")
    if not isinstance(kind, str) or kind.lower() not in _SPACES:
        raise InvalidInputError(
            f"{what}: unknown type {_short(kind)} (one of Discrete, Box, MultiDiscrete, "
            "MultiBinary)"
        )
    required, optional = _SPACES[kind.lower()]
    missing = [k for k in required if k not in space]
    if missing:
        raise InvalidInputError(f"{what}: a {kind} space needs {', '.join(missing)}")
    extra = sorted(str(k) for k in space if k not in ("type", *required, *optional))
    if extra:
        raise InvalidInputError(f"{what}: unknown field {_short(extra[0])} for a {kind} space")
    lower = kind.lower()
    if lower in ("discrete", "multibinary"):
        _ints(
            f"{what}: n",
            space["n"],
            1,
            listed=lower == "multibinary" and isinstance(space["n"], list),
        )
    elif lower == "box":
        _ints(f"{what}: shape", space["shape"], 0, listed=True)
    else:
        _ints(f"{what}: nvec", space["nvec"], 1, listed=True)
        if not space["nvec"]:
            raise InvalidInputError(f"{what}: nvec must not be empty")


def check_condition(what: str, spec: Any) -> None:
    """An initiation or termination spec. Its vocabulary belongs to the env family (the store
    holds any env), so only the form is checked here: a ``type``, when present, is a name, and
    a ``conjunction`` (a learnt option's condition) holds literals ``{dim >= 0, value 0|1}``."""
    if "type" not in spec:
        return
    kind = spec["type"]
    if not isinstance(kind, str) or not _IDENT_RE.fullmatch(kind):
        raise InvalidInputError(f"{what}: type must be a name, got {_short(kind)}")
    if kind != "conjunction":
        return
    lits = spec.get("literals", [])
    if not isinstance(lits, list):
        raise InvalidInputError(f"{what}: literals must be a list, got {_short(lits)}")
    for lit in lits:
        if not isinstance(lit, Mapping):
            raise InvalidInputError(f"{what}: a literal must be a dict, got {_short(lit)}")
        _ints(f"{what}: literal dim", lit.get("dim"), 0, listed=False)
        if lit.get("value") not in (0, 1) or isinstance(lit.get("value"), bool):
            raise InvalidInputError(
                f"{what}: a literal's value must be 0 or 1, got {_short(lit.get('value'))}"
            )


def _check_int(
    what: str, value: Any, *, minimum: int | None = None, maximum: int = INT64_MAX
) -> int | None:
    """An integer (not a bool) within ``[minimum, maximum]`` (default: SQLite's int64 range)."""
    if value is None:
        return None
    if isinstance(value, bool):
        raise InvalidInputError(f"{what} must be an integer, got {value!r}")
    try:
        out = operator.index(value)
    except TypeError:
        raise InvalidInputError(f"{what} must be an integer, got {_short(value)}") from None
    if minimum is not None and out < minimum:
        raise InvalidInputError(f"{what} must be >= {minimum}, got {_short(out)}")
    if out < INT64_MIN or out > maximum:
        raise InvalidInputError(f"{what} is out of range (at most {maximum}), got {_short(out)}")
    return out


def _short(value: Any, limit: int = 40) -> str:
    """``repr(value)`` cut to ``limit`` characters (a 5000-digit number in an error line)."""
    try:
        text = repr(value)
    except ValueError:  # an int beyond Python's str-conversion limit
        return f"<{type(value).__name__} of about {value.bit_length() * 0.30103:.0f} digits>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def parse_ref(ref: Any) -> tuple[str, int | None, str | None]:
    """Split a ref into ``(name, version, alias)``; exactly one of version/alias is set.

    ``"name"`` means ``name@latest``. Raises :class:`InvalidInputError` for a malformed ref.
    """
    if not isinstance(ref, str) or not ref:
        raise InvalidInputError(
            f"malformed option ref {_short(ref, 80)} (use name, name@3 or name@alias)"
        )
    name, sep, tail = ref.partition("@")
    if not _NAME_RE.fullmatch(name) or (sep and not tail):
        raise InvalidInputError(
            f"malformed option ref {_short(ref, 80)} (use name, name@3 or name@alias)"
        )
    if not sep:
        return name, None, "latest"
    if tail.isdigit() and not tail.isascii():
        raise InvalidInputError(
            f"malformed option ref {_short(ref, 80)} (a version is written in ASCII digits 0-9)"
        )
    if tail.isascii() and tail.isdigit():
        version = int(tail) if len(tail) <= 20 else INT64_MAX + 1
        if version < 1:
            raise InvalidInputError(f"malformed option ref {_short(ref, 80)} (versions start at 1)")
        if version > INT64_MAX:
            raise InvalidInputError(
                f"malformed option ref {_short(ref)} (version beyond {INT64_MAX})"
            )
        return name, version, None
    if not _ALIAS_RE.fullmatch(tail):
        raise InvalidInputError(
            f"malformed option ref {_short(ref, 80)} (use name, name@3 or name@alias)"
        )
    return name, None, tail


def _tags(tags: Any) -> list[str]:
    if isinstance(tags, str) or not isinstance(tags, (Sequence, set, frozenset, tuple)):
        raise InvalidInputError(f"tags must be a list of strings, got {tags!r}")
    out: list[str] = []
    for t in tags:
        if not isinstance(t, str) or not t.strip() or t != t.strip():
            raise InvalidInputError(f"invalid tag {t!r} (non-empty, no surrounding spaces)")
        check_text("a tag", t)
        if t not in out:
            out.append(t)
    return out


def _loads(what: str, text: Any, kind: type = dict) -> Any:
    """A JSON column read back; a hand-edited value that is not JSON of ``kind`` is an
    :class:`IntegrityError` naming it (never a traceback)."""
    try:
        value = json.loads(text)
    except (TypeError, ValueError, RecursionError):
        raise IntegrityError(
            f"{what} is not valid JSON (the file was edited outside optlib)"
        ) from None
    if not isinstance(value, kind):
        raise IntegrityError(
            f"{what} is JSON {type(value).__name__}, not {kind.__name__} "
            "(the file was edited outside optlib)"
        )
    return value


def _record(row: sqlite3.Row) -> OptionRecord:
    """An option row (read with ``sqlite3.Row``, columns :data:`_OPTION_COLS`) as a record."""
    what = f"option row {row['id']}"
    tags = _loads(f"{what}: tags", row["tags"], list)
    if not all(isinstance(t, str) for t in tags):
        raise IntegrityError(
            f"{what}: tags are not all strings (the file was edited outside optlib)"
        )
    for col in ("name", "env", "kind", "description", "abstraction"):
        if not isinstance(row[col], str):
            raise IntegrityError(f"{what}: {col} is not text (the file was edited outside optlib)")
    if not isinstance(row["version"], int) or isinstance(row["version"], bool):
        raise IntegrityError(
            f"{what}: version is not an integer (the file was edited outside optlib)"
        )
    return OptionRecord(
        id=row["id"],
        name=row["name"],
        version=row["version"],
        env=row["env"],
        kind=row["kind"],
        description=row["description"],
        abstraction=row["abstraction"],
        abstraction_params=_loads(f"{what}: abstraction_params", row["abstraction_params"]),
        action_space=_loads(f"{what}: action_space", row["action_space"]),
        initiation=_loads(f"{what}: initiation", row["initiation"]),
        termination=_loads(f"{what}: termination", row["termination"]),
        tags=tuple(tags),
        metadata=_loads(f"{what}: metadata", row["metadata"]),
        created_at=row["created_at"],
    )


def _key_vector(index: str, ref: str, vec: Any) -> np.ndarray:
    try:
        arr = np.asarray(vec)
    except (TypeError, ValueError):
        raise InvalidInputError(f"key of {ref} for index {index!r} is not an array") from None
    if arr.ndim != 1 or arr.size == 0 or arr.dtype.kind not in "biuf":
        raise InvalidInputError(
            f"key of {ref} for index {index!r} must be a non-empty 1-D numeric vector, "
            f"got {arr.dtype}{list(arr.shape)}"
        )
    arr = arr.astype("<f4")
    if not np.isfinite(arr).all():
        raise InvalidInputError(f"key of {ref} for index {index!r} contains NaN or inf")
    return arr
