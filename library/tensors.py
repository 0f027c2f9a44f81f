"""Named tensors <-> safetensors bytes, with a sha256 and a shape manifest.

Every blob of numbers optlib keeps (option weights, query-network weights, run artifacts) goes
through :func:`encode` before it is written and :func:`decode` when it is read back. ``decode``
checks the checksum first and then that the tensors are exactly the ones the manifest names
(same names, dtypes and shapes), so a corrupt or swapped blob is an error, never silent garbage.
Reading safetensors runs no code (tensors and a JSON header only), which is why it is the only
format used.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from typing import Any

import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load as _st_load
from safetensors.numpy import save as _st_save

from optlib.core.errors import IntegrityError, InvalidInputError

Manifest = dict[str, dict[str, Any]]
"""``{tensor name: {"dtype": "float32", "shape": [3, 4]}}``."""


def _as_array(what: str, name: str, value: Any) -> np.ndarray:
    # Accept torch tensors too (callers often hold them) without importing torch here.
    if hasattr(value, "detach") and hasattr(value, "cpu"):
        value = value.detach().cpu().numpy()
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{what} tensor {name!r} is not an array: {exc}") from None
    if arr.dtype.kind not in "biuf":
        raise InvalidInputError(
            f"{what} tensor {name!r} has dtype {arr.dtype} (need bool, int, uint or float)"
        )
    if arr.dtype.kind == "f" and arr.size and not np.isfinite(arr).all():
        raise InvalidInputError(f"{what} tensor {name!r} contains NaN or inf")
    # safetensors stores little-endian, C-contiguous data.
    return np.ascontiguousarray(arr, dtype=arr.dtype.newbyteorder("<"))


def encode(tensors: Mapping[str, Any], *, what: str = "weights") -> tuple[bytes, str, Manifest]:
    """Validate and serialise ``tensors``; return ``(bytes, sha256 hex, manifest)``.

    Raises :class:`InvalidInputError` (naming ``what`` and the tensor) for an empty mapping,
    a bad tensor name, a non-numeric array, or NaN/inf values.
    """
    if not isinstance(tensors, Mapping):
        raise InvalidInputError(f"{what} must be a mapping of name -> array, got {type(tensors)}")
    if not tensors:
        raise InvalidInputError(f"{what} is empty (pass None for no tensors)")
    arrays: dict[str, np.ndarray] = {}
    for name, value in tensors.items():
        if not isinstance(name, str) or not name or name.startswith("__"):
            raise InvalidInputError(f"{what} tensor name {name!r} must be a non-empty string")
        arrays[name] = _as_array(what, name, value)
    data = _st_save(arrays)
    manifest = {
        n: {"dtype": str(a.dtype.newbyteorder("=")), "shape": list(a.shape)}
        for n, a in arrays.items()
    }
    return data, hashlib.sha256(data).hexdigest(), manifest


def decode(data: bytes, sha256: str, manifest: Manifest, *, what: str) -> dict[str, np.ndarray]:
    """Verify ``data`` against ``sha256`` and ``manifest`` and return the tensors.

    Raises :class:`IntegrityError` naming ``what`` when the checksum, the format, or any tensor's
    name, dtype or shape does not match.
    """
    actual = hashlib.sha256(data).hexdigest()
    if actual != sha256:
        raise IntegrityError(
            f"{what}: checksum mismatch (stored sha256 {sha256[:12]}..., data {actual[:12]}...)"
        )
    try:
        tensors = _st_load(bytes(data))
    except (SafetensorError, ValueError) as exc:
        raise IntegrityError(f"{what}: not a valid safetensors blob ({exc})") from None
    if set(tensors) != set(manifest):
        raise IntegrityError(
            f"{what}: tensors {sorted(tensors)} do not match the manifest {sorted(manifest)}"
        )
    for name, arr in tensors.items():
        want = manifest[name]
        if list(arr.shape) != list(want["shape"]) or str(arr.dtype) != want["dtype"]:
            raise IntegrityError(
                f"{what}: tensor {name!r} is {arr.dtype}{list(arr.shape)}, "
                f"manifest says {want['dtype']}{want['shape']}"
            )
    # Preserve the caller's insertion order (safetensors sorts names).
    return {name: tensors[name] for name in manifest}


def sha256_hex(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()
