"""The pre-encoded options of the env families, as records ready for a library.

Each family's ``api.option_specs()`` lists its options; this turns them into ``(family, fields)``
pairs with the provenance that every built-in carries (``metadata.builtin`` and the lineage
source). Storing them is the library's job (``optlib.library.register_options``): the envs never
import the store.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from typing import Any

from optlib.core.errors import InvalidInputError
from optlib.envs.catalog import families as all_families
from optlib.envs.catalog import family

#: The spec keys that are columns of an option; every other key goes into its metadata.
SPEC_FIELDS = (
    "kind",
    "description",
    "initiation",
    "termination",
    "action_space",
    "tags",
    "abstraction",
    "abstraction_params",
)
_JSON_FIELDS = ("initiation", "termination", "action_space", "abstraction_params", "metadata")


def _decoded(fam: str, spec: dict) -> dict:
    """Dict fields may come as JSON text (some catalogues write them so); decode them."""
    out = dict(spec)
    for key in _JSON_FIELDS:
        if isinstance(out.get(key), str):
            try:
                out[key] = json.loads(out[key])
            except ValueError:
                raise InvalidInputError(
                    f"{fam} option {spec['name']!r}: {key} is neither a dict nor JSON text"
                ) from None
    return out


def builtin_specs(
    families: Iterable[str] | None = None, *, exclude: Sequence[str] = ()
) -> list[tuple[str, dict[str, Any]]]:
    """``(family, fields)`` for every pre-encoded option of ``families`` (all by default).

    ``fields`` holds ``name`` plus the keyword arguments of ``OptionLibrary.add``. Names in
    ``exclude`` are left out (a stream's removed options). A family whose api cannot be imported
    raises: a broken family is never skipped silently.
    """
    out: list[tuple[str, dict[str, Any]]] = []
    for fam in all_families() if families is None else families:
        api = family(fam)
        for spec in api.option_specs():
            if not isinstance(spec, dict) or "name" not in spec:
                raise InvalidInputError(f"{fam} option spec {spec!r} has no name")
            if spec["name"] in exclude:
                continue
            spec = _decoded(fam, spec)
            extra = {k: v for k, v in spec.items() if k not in (*SPEC_FIELDS, "name", "metadata")}
            fields = {k: spec[k] for k in SPEC_FIELDS if spec.get(k) is not None}
            fields.setdefault("kind", "scripted")
            fields["metadata"] = {**spec.get("metadata", {}), "builtin": True, **extra}
            fields["lineage"] = {"source": getattr(api, "__name__", fam)}
            out.append((fam, {"name": spec["name"], **fields}))
    return out
