"""What an option record must be for the env layer: its abstraction, its conditions' types.

The store holds any env and checks a record's form only (``optlib.library.records``): which
abstractions exist and which initiation / termination types an env family's options use are
the env layer's, so ``optlib import`` checks an export against them here before the library
is opened.
"""

from __future__ import annotations

from typing import Any

from optlib.core.errors import InvalidInputError
from optlib.core.text import safe_text

# A learnt (neural) option's conditions are conjunctions (optlib.adaptation.conditions).
_NEURAL_CONDITION_TYPES = frozenset({"conjunction"})


def _family_types(env: str, field: str) -> frozenset[str] | None:
    """The ``type`` values the pre-encoded options of family ``env`` use in ``field`` (None:
    ``env`` is no family of this optlib, whose vocabulary is unknown here)."""
    from optlib.envs.builtins import builtin_specs
    from optlib.envs.catalog import families

    if env not in families():
        return None
    specs = [fields.get(field) or {} for _, fields in builtin_specs([env])]
    return frozenset(s["type"] for s in specs if isinstance(s.get("type"), str))


def check_env_fields(option: dict[str, Any], where: str) -> None:
    """Refuse an option record (an export's ``option``) whose abstraction is unknown or whose
    params it does not take, or whose initiation / termination ``type`` is not one its kind
    (neural: ``conjunction``) or its env family's options use."""
    from optlib.envs.abstraction import abstraction_names, from_spec

    name = option.get("abstraction", "none")
    if name not in abstraction_names():
        raise InvalidInputError(
            f"{where}: unknown abstraction {safe_text(repr(name)[:60])} "
            f"(one of {', '.join(abstraction_names())})"
        )
    params = option.get("abstraction_params") or {}
    if isinstance(params, dict):  # a non-dict is refused by the store's own checks
        try:
            from_spec(name, params)
        except InvalidInputError as exc:
            raise InvalidInputError(f"{where}: abstraction_params: {exc}") from None
    for field in ("initiation", "termination"):
        spec = option.get(field)
        if not isinstance(spec, dict) or "type" not in spec:
            continue
        known = (
            _NEURAL_CONDITION_TYPES
            if option.get("kind") == "neural"
            else _family_types(str(option.get("env")), field)
        )
        if known is not None and spec["type"] not in known:
            of = "neural options" if option.get("kind") == "neural" else f"{option['env']} options"
            raise InvalidInputError(
                f"{where}: unknown {field} type {safe_text(repr(spec['type'])[:60])} for {of} "
                f"(known: {', '.join(sorted(known)) or 'none'})"
            )
