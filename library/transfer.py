"""The portable export file of one option: a zip holding a manifest and the weights.

Layout (format ``optlib-option``, version 1)::

    manifest.json        the option record, its lineage, and the weights' sha256 + tensor shapes
    manifest.sha256      sha256 (hex) of manifest.json, so an edited manifest is caught
    weights.safetensors  the weights blob, exactly as stored (absent if the option has none)

Reading verifies everything (zip structure and CRCs, the manifest checksum, the weights' sha256
and shapes) before returning, so a truncated or tampered file is an :class:`IntegrityError` and
nothing is imported.
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

from optlib.core.errors import IntegrityError, NotFoundError
from optlib.core.version import code_version
from optlib.library import tensors as _tensors

if TYPE_CHECKING:
    from optlib.library.store import OptionRecord

FORMAT = "optlib-option"
FORMAT_VERSION = 1
MANIFEST, CHECKSUM, WEIGHTS = "manifest.json", "manifest.sha256", "weights.safetensors"


def _label(file: Any) -> str:
    return (
        os.fspath(file)
        if isinstance(file, (str, os.PathLike))
        else getattr(file, "name", "export file")
    )


def write_export(
    file: str | os.PathLike | Any,
    rec: OptionRecord,
    lineage: dict[str, Any],
    weights: tuple[bytes, str, dict] | None,
) -> None:
    """Write one option to ``file`` (a path, written atomically, or a binary file object)."""
    option = rec.to_dict()
    for k in ("id", "ref"):
        option.pop(k)
    manifest = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "option": option,
        "lineage": lineage,
        "weights": None
        if weights is None
        else {
            "file": WEIGHTS,
            "sha256": weights[1],
            "nbytes": len(weights[0]),
            "tensors": weights[2],
        },
        "exported_by": code_version(),
    }
    body = json.dumps(manifest, indent=2).encode()

    def write(target: Any) -> None:
        with zipfile.ZipFile(target, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            zf.writestr(MANIFEST, body)
            zf.writestr(CHECKSUM, _tensors.sha256_hex(body) + "\n")
            if weights is not None:
                zf.writestr(WEIGHTS, weights[0])

    if not isinstance(file, (str, os.PathLike)):
        write(file)
        return
    path = Path(file)
    if not path.parent.exists():
        raise NotFoundError(f"cannot export to {path}: folder {path.parent} does not exist")
    # Write next to the target and rename, so a crash never leaves half a file under its name.
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def read_export(file: str | os.PathLike | Any) -> dict[str, Any]:
    """Read and verify an export: ``{"option", "lineage", "weights": (bytes, sha, manifest) | None,
    "sha256": manifest checksum}``. Raises :class:`IntegrityError` for anything off."""
    label = _label(file)
    if isinstance(file, (str, os.PathLike)) and not Path(file).is_file():
        raise NotFoundError(f"export file {label} does not exist")
    try:
        with zipfile.ZipFile(file) as zf:
            names = set(zf.namelist())
            if not {MANIFEST, CHECKSUM} <= names or names - {MANIFEST, CHECKSUM, WEIGHTS}:
                raise IntegrityError(
                    f"{label} is not an optlib export (unexpected contents {sorted(names)})"
                )
            body = zf.read(MANIFEST)
            checksum = zf.read(CHECKSUM).decode("ascii", "replace").strip()
            data = zf.read(WEIGHTS) if WEIGHTS in names else None
    except IntegrityError:
        raise
    except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, OSError, ValueError) as exc:
        raise IntegrityError(
            f"{label} is not a readable optlib export (truncated or corrupt: {exc})"
        ) from None
    if _tensors.sha256_hex(body) != checksum:
        raise IntegrityError(f"{label}: manifest checksum mismatch (the file was modified)")
    try:
        manifest = json.loads(body)
    except ValueError:
        raise IntegrityError(f"{label}: manifest is not JSON") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise IntegrityError(f"{label} is not an optlib option export")
    if manifest.get("format_version") != FORMAT_VERSION:
        raise IntegrityError(
            f"{label} has export format version {manifest.get('format_version')}, "
            f"this optlib reads {FORMAT_VERSION}"
        )
    option, winfo = manifest.get("option"), manifest.get("weights")
    if not isinstance(option, dict) or not isinstance(manifest.get("lineage"), dict):
        raise IntegrityError(f"{label}: manifest lacks the option record")
    weights = None
    if winfo is not None or data is not None:
        if winfo is None or data is None:
            raise IntegrityError(f"{label}: weights and manifest disagree (one is missing)")
        _tensors.decode(data, winfo["sha256"], winfo["tensors"], what=f"weights in {label}")
        weights = (data, winfo["sha256"], winfo["tensors"])
    return {
        "option": option,
        "lineage": manifest["lineage"],
        "weights": weights,
        "sha256": checksum,
    }
