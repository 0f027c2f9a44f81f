"""Register the pre-encoded options of every env family into a library (``optlib init``)."""

from __future__ import annotations

import json
import warnings
from typing import TYPE_CHECKING

from optlib.core.errors import InvalidInputError

if TYPE_CHECKING:
    from optlib.library.store import OptionLibrary

_SPEC_FIELDS = (
    "description",
    "initiation",
    "termination",
    "action_space",
    "tags",
    "abstraction",
    "abstraction_params",
)


def _family_api(fam: str):
    """The family's ``api`` module, or None while that family is not written (yet)."""
    from optlib.envs.catalog import family

    try:
        return family(fam)
    except ModuleNotFoundError as exc:
        if exc.name and (
            exc.name == f"optlib.envs.{fam}" or exc.name.startswith(f"optlib.envs.{fam}.")
        ):
            return None
        warnings.warn(f"env family {fam} skipped: {exc}", stacklevel=3)
        return None
    except ImportError as exc:
        warnings.warn(f"env family {fam} skipped: {exc}", stacklevel=3)
        return None


def _decode_json_fields(fam: str, spec: dict) -> dict:
    """Dict fields may come as JSON text (they are library rows); decode them."""
    out = dict(spec)
    for key in ("initiation", "termination", "action_space", "abstraction_params"):
        if isinstance(out.get(key), str):
            try:
                out[key] = json.loads(out[key])
            except ValueError:
                raise InvalidInputError(
                    f"{fam} option {spec['name']!r}: {key} is neither a dict nor JSON text"
                ) from None
    return out


def register_builtin_options(lib: OptionLibrary) -> int:
    """Add the pre-encoded options (``api.option_specs()``) of every importable env family.

    An option whose name already exists for that env is left alone, so this is idempotent.
    All of it is one transaction. Returns the number of options added.
    """
    from optlib.envs.catalog import ENV_FAMILIES

    added = 0
    with lib.transaction():
        for fam in ENV_FAMILIES:
            api = _family_api(fam)
            if api is None:
                continue
            have = {r.name for r in lib.find(env=fam, all_versions=True)}
            for spec in api.option_specs():
                if not isinstance(spec, dict) or "name" not in spec:
                    raise InvalidInputError(f"{fam} option spec {spec!r} has no name")
                if spec["name"] in have:
                    continue
                spec = _decode_json_fields(fam, spec)
                extra = {k: v for k, v in spec.items() if k not in (*_SPEC_FIELDS, "name", "kind")}
                lib.add(
                    spec["name"],
                    env=fam,
                    kind=spec.get("kind", "scripted"),
                    metadata={"builtin": True, **extra},
                    lineage={"source": f"optlib.envs.{fam}.api"},
                    **{k: spec[k] for k in _SPEC_FIELDS if spec.get(k) is not None},
                )
                have.add(spec["name"])
                added += 1
    return added
