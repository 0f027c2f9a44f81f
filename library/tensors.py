"""Named tensors <-> safetensors bytes, with a sha256 and a shape manifest.

Every blob of numbers optlib keeps (option weights, query-network weights, run artifacts) goes
through :func:`encode` before it is written and :func:`decode` when it is read back. ``decode``
checks the checksum first, then that the tensors are exactly the ones the manifest names (same
names, dtypes and shapes) and hold no NaN or inf, so a corrupt, swapped or foreign blob is an
error, never silent garbage. Reading safetensors runs no code (tensors and a JSON header only),
which is why it is the only format used.

``encode(..., compact=True)`` (run artifacts) stores a large tensor whose values are all 0 and
1 bit-packed (``np.packbits``), and one of small whole numbers (0..255) as uint8; the manifest
entry keeps the tensor's own dtype and shape and names the ``encoding`` (``"bits"`` or
``"uint8"``), and ``decode`` gives back exactly the array that was stored.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load as _st_load
from safetensors.numpy import save as _st_save

from optlib.core.errors import IntegrityError, InvalidInputError

Manifest = dict[str, dict[str, Any]]
"""``{tensor name: {"dtype": "float32", "shape": [3, 4]}}`` (plus ``"encoding"`` when compact)."""

COMPACT_MIN_ELEMENTS = 1024
"""Smaller tensors are stored as they are (packing them saves next to nothing)."""
ENCODINGS = ("bits", "uint8")
_DTYPES = frozenset(
    "bool int8 int16 int32 int64 uint8 uint16 uint32 uint64 float16 float32 float64".split()
)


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


def _compact(arr: np.ndarray) -> tuple[str, np.ndarray] | None:
    """``(encoding, stored array)`` for a large tensor of 0/1 or of small whole numbers."""
    if arr.size < COMPACT_MIN_ELEMENTS:
        return None
    flat = arr.reshape(-1)
    if arr.dtype.kind == "f":
        if np.signbit(flat).any():  # -0.0 would come back as +0.0
            return None
        whole = bool((flat == np.floor(flat)).all())
    else:
        whole = True
    if not whole:
        return None
    lo, hi = flat.min(), flat.max()
    if lo >= 0 and hi <= 1:
        return "bits", np.packbits(flat.astype(bool))
    if lo >= 0 and hi <= 255 and arr.dtype != np.uint8:
        return "uint8", flat.astype(np.uint8).reshape(arr.shape)
    return None


def encode(
    tensors: Mapping[str, Any], *, what: str = "weights", compact: bool = False
) -> tuple[bytes, str, Manifest]:
    """Validate and serialise ``tensors``; return ``(bytes, sha256 hex, manifest)``.

    Raises :class:`InvalidInputError` (naming ``what`` and the tensor) for an empty mapping,
    a bad tensor name, a non-numeric array, or NaN/inf values. ``compact`` stores 0/1 tensors
    bit-packed and small whole numbers as uint8 (see the module docstring).
    """
    if not isinstance(tensors, Mapping):
        raise InvalidInputError(f"{what} must be a mapping of name -> array, got {type(tensors)}")
    if not tensors:
        raise InvalidInputError(f"{what} is empty (pass None for no tensors)")
    arrays: dict[str, np.ndarray] = {}
    manifest: Manifest = {}
    for name, value in tensors.items():
        if not isinstance(name, str) or not name or name.startswith("__"):
            raise InvalidInputError(f"{what} tensor name {name!r} must be a non-empty string")
        arr = _as_array(what, name, value)
        entry: dict[str, Any] = {
            "dtype": str(arr.dtype.newbyteorder("=")),
            "shape": list(arr.shape),
        }
        packed = _compact(arr) if compact else None
        if packed is not None:
            entry["encoding"], arr = packed
        arrays[name] = arr
        manifest[name] = entry
    data = _st_save(arrays)
    return data, hashlib.sha256(data).hexdigest(), manifest


def check_manifest(manifest: Any, *, what: str) -> Manifest:
    """A tensor manifest read from a file: ``{name: {"dtype", "shape"[, "encoding"]}}`` with a
    known dtype and a shape of non-negative ints; anything else is an :class:`IntegrityError`."""
    if not isinstance(manifest, Mapping) or not manifest:
        raise IntegrityError(f"{what}: the tensor manifest is not a non-empty mapping")
    for name, want in manifest.items():
        if not isinstance(name, str) or not isinstance(want, Mapping):
            raise IntegrityError(f"{what}: manifest entry {str(name)[:40]!r} is malformed")
        shape, dtype = want.get("shape"), want.get("dtype")
        if dtype not in _DTYPES:
            raise IntegrityError(f"{what}: tensor {name[:40]!r} has unknown dtype {dtype!r:.40}")
        if (
            not isinstance(shape, list)
            or len(shape) > 32
            or not all(isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in shape)
        ):
            raise IntegrityError(f"{what}: tensor {name[:40]!r} has a malformed shape")
        if want.get("encoding") is not None and want["encoding"] not in ENCODINGS:
            raise IntegrityError(
                f"{what}: tensor {name[:40]!r} has unknown encoding {want['encoding']!r:.40}"
            )
    return dict(manifest)  # type: ignore[arg-type]


def _expand(arr: np.ndarray, want: Mapping[str, Any], name: str, what: str) -> np.ndarray:
    """The stored (possibly compact) array as the manifest's dtype and shape."""
    shape, dtype, enc = list(want["shape"]), want["dtype"], want.get("encoding")
    if enc is None:
        if list(arr.shape) != shape or str(arr.dtype) != dtype:
            raise IntegrityError(
                f"{what}: tensor {name!r} is {arr.dtype}{list(arr.shape)}, "
                f"manifest says {dtype}{shape}"
            )
        return arr
    n = math.prod(shape)
    stored = [(n + 7) // 8] if enc == "bits" else shape
    if arr.dtype != np.uint8 or list(arr.shape) != stored:
        raise IntegrityError(
            f"{what}: tensor {name!r} is {arr.dtype}{list(arr.shape)}, its {enc} encoding "
            f"of {dtype}{shape} should be uint8{stored}"
        )
    if enc == "bits":
        return np.unpackbits(arr, count=n).astype(dtype).reshape(shape)
    return arr.astype(dtype)


def decode(data: bytes, sha256: str, manifest: Manifest, *, what: str) -> dict[str, np.ndarray]:
    """Verify ``data`` against ``sha256`` and ``manifest`` and return the tensors.

    Raises :class:`IntegrityError` naming ``what`` when the checksum, the format, any tensor's
    name, dtype or shape does not match, or a float tensor holds NaN or inf (optlib never
    stores those, so the blob came from elsewhere).
    """
    if not isinstance(data, (bytes, bytearray, memoryview)) or not isinstance(sha256, str):
        raise IntegrityError(f"{what}: the stored blob or its checksum is missing")
    actual = hashlib.sha256(data).hexdigest()
    if actual != sha256:
        raise IntegrityError(
            f"{what}: checksum mismatch (stored sha256 {sha256[:12]}..., data {actual[:12]}...)"
        )
    manifest = check_manifest(manifest, what=what)
    try:
        tensors = _st_load(bytes(data))
    except (SafetensorError, ValueError) as exc:
        raise IntegrityError(f"{what}: not a valid safetensors blob ({exc})") from None
    if set(tensors) != set(manifest):
        raise IntegrityError(
            f"{what}: tensors {sorted(tensors)[:8]} do not match the manifest "
            f"{sorted(manifest)[:8]}"
        )
    out: dict[str, np.ndarray] = {}
    # Preserve the caller's insertion order (safetensors sorts names).
    for name in manifest:
        arr = _expand(tensors[name], manifest[name], name, what)
        if arr.dtype.kind == "f" and arr.size and not np.isfinite(arr).all():
            raise IntegrityError(f"{what}: tensor {name!r} contains NaN or inf")
        out[name] = arr
    return out


def sha256_hex(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()
