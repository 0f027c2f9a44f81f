"""An option version's weights: one safetensors blob with its sha256, verified when read.

:class:`WeightsMixin` is mixed into :class:`~optlib.library.store.OptionLibrary` (it uses the
library's ``conn`` and the options mixin's ``_row``).
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from optlib.core.errors import NotFoundError
from optlib.library import tensors as _tensors
from optlib.library.connection import named_rows
from optlib.library.records import _loads


class WeightsMixin:
    """The weights of an :class:`OptionLibrary`'s options."""

    def _insert_weights(self, option_id: int, blob: tuple[bytes, str, dict]) -> None:
        """Store an encoded blob ``(data, sha256, manifest)`` for a new option row."""
        data, sha, manifest = blob
        self.conn.execute(
            "INSERT INTO weights (option_id, format, tensors, nbytes, sha256, data) "
            "VALUES (?, 'safetensors', ?, ?, ?, ?)",
            (option_id, json.dumps(manifest), len(data), sha, data),
        )

    def has_weights(self, ref: str) -> bool:
        """True if the option ``ref`` names has stored weights."""
        option_id = self._row(ref)["id"]
        return (
            self.conn.execute("SELECT 1 FROM weights WHERE option_id = ?", (option_id,)).fetchone()
            is not None
        )

    def weights_info(self, ref: str) -> dict[str, Any] | None:
        """``{format, tensors, nbytes, sha256}`` of the option's weights (not verified), or None."""
        option_id = self._row(ref)["id"]
        row = named_rows(
            self.conn,
            "SELECT format, tensors, nbytes, sha256 FROM weights WHERE option_id = ?",
            (option_id,),
        ).fetchone()
        if row is None:
            return None
        return {
            "format": row["format"],
            "tensors": _loads(f"weights manifest of option row {option_id}", row["tensors"]),
            "nbytes": row["nbytes"],
            "sha256": row["sha256"],
        }

    def weights(self, ref: str) -> dict[str, np.ndarray]:
        """The option's tensors, verified against their sha256 and shape manifest.

        Raises :class:`NotFoundError` if it has none, :class:`IntegrityError` if corrupt.
        """
        row = self._row(ref)
        w = named_rows(
            self.conn,
            "SELECT tensors, sha256, CAST(data AS BLOB) AS data FROM weights WHERE option_id = ?",
            (row["id"],),
        ).fetchone()
        exact = f"{row['name']}@{row['version']}"
        if w is None:
            raise NotFoundError(f"option {exact} has no weights")
        what = f"weights of {exact}"
        return _tensors.decode(
            w["data"], w["sha256"], _loads(f"{what}: manifest", w["tensors"]), what=what
        )
