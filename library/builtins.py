"""Register option records (e.g. the env families' pre-encoded options) into a library."""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

from optlib.core.errors import InvalidInputError

if TYPE_CHECKING:
    from optlib.library.store import OptionLibrary


def register_options(lib: OptionLibrary, specs: Iterable[tuple[str, dict[str, Any]]]) -> int:
    """Add each ``(env, fields)`` whose name that env does not hold yet; return how many.

    ``fields`` is ``name`` plus ``OptionLibrary.add``'s keyword arguments (as
    ``optlib.envs.builtins.builtin_specs`` gives them). Existing names are left alone (retired ones
    too: a retired pre-encoded option stays retired), so this is idempotent; all of it is one
    transaction.
    """
    added = 0
    held: dict[str, set[str]] = {}
    with lib.transaction():
        for env, fields in specs:
            have = held.setdefault(
                env, {r.name for r in lib.find(env=env, all_versions=True, include_retired=True)}
            )
            fields = dict(fields)
            name = fields.pop("name")
            if name in have:
                continue
            try:
                lib.add(name, env=env, **fields)
            except InvalidInputError as exc:  # say whose row it is: a plugin's spec, say
                if str(exc).startswith(f"option {name!r}"):
                    raise
                raise InvalidInputError(f"{env} option {name!r}: {exc}") from None
            have.add(name)
            added += 1
    return added
