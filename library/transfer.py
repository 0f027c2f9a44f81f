"""The portable export file of one option: a zip holding a manifest and the weights.

Layout (format ``optlib-option``, version 1)::

    manifest.json        the option record, its lineage, and the weights' sha256 + tensor shapes
    manifest.sha256      sha256 (hex) of manifest.json, so an edited manifest is caught
    weights.safetensors  the weights blob, exactly as stored (absent if the option has none)

Reading verifies everything (zip structure and CRCs, the manifest checksum, the weights' sha256
and shapes, no NaN or inf) before returning, so a truncated or tampered file is an
:class:`IntegrityError` and nothing is imported. Reading is bounded: a file with more than
:data:`MAX_ENTRIES` entries, a repeated entry name, or members that unpack to more than
:data:`MAX_MANIFEST_BYTES` / :data:`MAX_WEIGHTS_BYTES` (:data:`MAX_UNCOMPRESSED_BYTES` in all)
is refused before it is unpacked, and no member is read past its limit (a zip bomb costs at most
the limit in memory). The checksums guard against damage, not against a forger: whoever edits a
file can recompute them.
"""

from __future__ import annotations

import dataclasses
import json
import os
import secrets
import struct
import zipfile
import zlib
from pathlib import Path
from typing import Any

from optlib.core.errors import IntegrityError, InvalidInputError, NotFoundError
from optlib.core.version import code_version
from optlib.library import tensors as _tensors
from optlib.library.paths import check_new_or_regular, require_regular, stat_path
from optlib.library.records import OptionRecord, check_action_space, check_condition

FORMAT = "optlib-option"
FORMAT_VERSION = 1
MANIFEST, CHECKSUM, WEIGHTS = "manifest.json", "manifest.sha256", "weights.safetensors"

MAX_ENTRIES = 3
"""Entries of an export zip: the manifest, its checksum and the weights."""
MAX_MANIFEST_BYTES = 4 * 2**20
"""Unpacked size of ``manifest.json`` (an option record is a few KiB)."""
MAX_CHECKSUM_BYTES = 1024
"""Unpacked size of ``manifest.sha256`` (64 hex digits and a newline)."""
MAX_WEIGHTS_BYTES = 64 * 2**20
"""Unpacked size of ``weights.safetensors`` (optlib's largest options hold under 1 MiB)."""
MAX_UNCOMPRESSED_BYTES = MAX_MANIFEST_BYTES + MAX_CHECKSUM_BYTES + MAX_WEIGHTS_BYTES
"""Unpacked size of all entries together."""
_LIMITS = {MANIFEST: MAX_MANIFEST_BYTES, CHECKSUM: MAX_CHECKSUM_BYTES, WEIGHTS: MAX_WEIGHTS_BYTES}
_EOCD = b"PK\x05\x06"
MANIFEST_FIELDS = frozenset(
    ("format", "format_version", "option", "lineage", "weights", "exported_by")
)
"""The keys of ``manifest.json``; any other is refused (it would be dropped on import)."""
OPTION_FIELDS = frozenset(f.name for f in dataclasses.fields(OptionRecord)) - {"id"}
"""The keys of the manifest's option record (:class:`OptionRecord`'s fields but its ``id``)."""
WEIGHTS_FIELDS = frozenset(("file", "sha256", "nbytes", "tensors"))
"""The keys of the manifest's weights entry."""


def _label(file: Any) -> str:
    return (
        os.fspath(file)
        if isinstance(file, (str, os.PathLike))
        else getattr(file, "name", "export file")
    )


def _new_temp_file(folder: Path) -> tuple[int, str]:
    """A new file beside the target, created with mode 0666 less the umask (as a plain write
    would make it; mkstemp's is 0600, wrong for a file made to be shared)."""
    for _ in range(100):
        tmp = os.path.join(folder, f".optlib-export-{secrets.token_hex(8)}.tmp")
        try:
            return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666), tmp
        except FileExistsError:
            continue
    raise InvalidInputError(f"cannot write in {folder}: no free temporary name")


def check_export_target(file: str | os.PathLike, *, force: bool) -> None:
    """Refuse an export path before anything is read or written: an existing file without
    ``force``, anything but a regular file or a new name in an existing folder (a directory,
    a device such as ``/dev/full``, a FIFO, a symbolic link), a name too long, a loop."""
    st = check_new_or_regular(file, "export file", InvalidInputError)
    if st is not None and not force:
        raise InvalidInputError(f"{os.fspath(file)} exists (use --force to replace it)")


def write_export(
    file: str | os.PathLike | Any,
    rec: OptionRecord,
    lineage: dict[str, Any],
    weights: tuple[bytes, str, dict] | None,
) -> None:
    """Write one option to ``file`` (a path, written atomically, or a binary file object).

    A path is written to a temporary file in the same folder, flushed and fsynced, then
    renamed over ``file`` (which must be a new name or a regular file): a crash or a full disk
    never leaves half a file under its name, and a device or FIFO is never replaced.
    """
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
    check_export_target(path, force=True)
    # Write next to the target and rename, so a crash never leaves half a file under its name.
    tmp = None
    try:
        fd, tmp = _new_temp_file(path.parent)
        if path.exists():  # --force: the replaced file keeps its mode
            os.chmod(tmp, path.stat().st_mode & 0o7777)
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)
        raise InvalidInputError(f"cannot write {path}: {exc.strerror or exc}") from None
    except BaseException:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)
        raise
    try:  # the rename itself survives a power loss once the folder is synced
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except OSError:
        pass


def _check_directory(fh: Any, label: str) -> None:
    """Read the zip's end record before zipfile parses the central directory: refuse more
    than :data:`MAX_ENTRIES` entries (or a zip64 file) without building a list of them."""
    fh.seek(0, os.SEEK_END)
    size = fh.tell()
    tail_len = min(size, 22 + 65535)
    fh.seek(size - tail_len)
    tail = fh.read(tail_len)
    at = tail.rfind(_EOCD)
    if at < 0 or len(tail) - at < 22:
        raise IntegrityError(
            f"{label} is not a readable optlib export (truncated or corrupt: no zip end record)"
        )
    _, _, _, n_here, n_total, cd_size, _ = struct.unpack("<4sHHHHII", tail[at : at + 20])
    if max(n_here, n_total) > MAX_ENTRIES or cd_size > MAX_ENTRIES * (46 + 65535 * 3):
        raise IntegrityError(
            f"{label} is not an optlib export ({max(n_here, n_total)} entries; an export has at "
            f"most {MAX_ENTRIES})"
        )
    fh.seek(0)


def _read_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, label: str) -> bytes:
    limit = _LIMITS[info.filename]
    if info.file_size > limit:
        raise IntegrityError(
            f"{label}: {info.filename} unpacks to {info.file_size} bytes, over the limit of "
            f"{limit} bytes"
        )
    with zf.open(info) as member:
        data = member.read(limit + 1)
    if len(data) > limit:  # cannot happen past zipfile's own size check; kept as a guard
        raise IntegrityError(f"{label}: {info.filename} is larger than the limit of {limit} bytes")
    return data


def _refuse_unknown(label: str, where: str, obj: dict, known: frozenset[str]) -> None:
    """Refuse keys this format does not define: import would drop them silently."""
    unknown = sorted(str(k) for k in obj if k not in known)
    if unknown:
        names = ", ".join(repr(k[:40]) for k in unknown[:3])
        more = f" and {len(unknown) - 3} more" if len(unknown) > 3 else ""
        raise IntegrityError(f"{label}: unknown field {names}{more} in {where}")


def read_export(file: str | os.PathLike | Any) -> dict[str, Any]:
    """Read and verify an export: ``{"option", "lineage", "weights": (bytes, sha, manifest) | None,
    "sha256": manifest checksum}``. Raises :class:`IntegrityError` for anything off."""
    label = _label(file)
    if isinstance(file, (str, os.PathLike)):
        st = stat_path(file, "export file", NotFoundError)
        if st is None:
            raise NotFoundError(f"export file {label} does not exist")
        require_regular(st, file, "export file", InvalidInputError)
    try:
        fh = open(file, "rb") if isinstance(file, (str, os.PathLike)) else file
        try:
            _check_directory(fh, label)
            with zipfile.ZipFile(fh) as zf:
                infos = zf.infolist()
                names = [i.filename for i in infos]
                if len(set(names)) != len(names):
                    raise IntegrityError(
                        f"{label} is not an optlib export (an entry name appears twice)"
                    )
                by_name = {i.filename: i for i in infos}
                if not {MANIFEST, CHECKSUM} <= set(names) or set(names) - set(_LIMITS):
                    raise IntegrityError(
                        f"{label} is not an optlib export (unexpected contents {sorted(names)[:5]})"
                    )
                total = sum(i.file_size for i in infos)
                if total > MAX_UNCOMPRESSED_BYTES:
                    raise IntegrityError(
                        f"{label}: its entries unpack to {total} bytes, over the limit of "
                        f"{MAX_UNCOMPRESSED_BYTES} bytes"
                    )
                body = _read_member(zf, by_name[MANIFEST], label)
                checksum = (
                    _read_member(zf, by_name[CHECKSUM], label).decode("ascii", "replace").strip()
                )
                data = _read_member(zf, by_name[WEIGHTS], label) if WEIGHTS in by_name else None
        finally:
            if fh is not file:
                fh.close()
    except IntegrityError:
        raise
    except (
        zipfile.BadZipFile,
        zipfile.LargeZipFile,
        EOFError,
        OSError,
        ValueError,
        NotImplementedError,
        RuntimeError,
        struct.error,
        zlib.error,  # a damaged deflate stream fails before zipfile's CRC check can
    ) as exc:
        raise IntegrityError(
            f"{label} is not a readable optlib export (truncated or corrupt: {exc})"
        ) from None
    if _tensors.sha256_hex(body) != checksum:
        raise IntegrityError(f"{label}: manifest checksum mismatch (the file was modified)")
    try:
        manifest = json.loads(body)
    except (ValueError, RecursionError):
        raise IntegrityError(f"{label}: manifest is not JSON") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise IntegrityError(f"{label} is not an optlib option export")
    fv = manifest.get("format_version")
    if isinstance(fv, bool) or fv != FORMAT_VERSION:  # true == 1 in Python, not in the format
        raise IntegrityError(
            f"{label} has export format version {str(manifest.get('format_version'))[:20]}, "
            f"this optlib reads {FORMAT_VERSION}"
        )
    option, winfo = manifest.get("option"), manifest.get("weights")
    _refuse_unknown(label, "the manifest", manifest, MANIFEST_FIELDS)
    if not isinstance(option, dict) or not isinstance(manifest.get("lineage"), dict):
        raise IntegrityError(f"{label}: manifest lacks the option record")
    _refuse_unknown(label, "the option record", option, OPTION_FIELDS)
    for key in ("name", "env", "kind"):
        if not isinstance(option.get(key), str):
            raise IntegrityError(f"{label}: the option record has no {key}")
    version = option.get("version")
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise IntegrityError(f"{label}: the option record has no version (an integer >= 1)")
    # the store checks these again on insert; here a bad file fails before a library is opened
    if isinstance(option.get("action_space"), dict):
        check_action_space(f"{label}: action_space", option["action_space"])
    for key in ("initiation", "termination"):
        if isinstance(option.get(key), dict):
            check_condition(f"{label}: {key}", option[key])
    if option["kind"] == "neural" and winfo is None and data is None:
        # a neural option is its network: without weights it could never be loaded or run
        raise IntegrityError(f"{label}: the option is kind 'neural' but the export has no weights")
    weights = None
    if winfo is not None or data is not None:
        if winfo is None or data is None:
            raise IntegrityError(f"{label}: weights and manifest disagree (one is missing)")
        if not isinstance(winfo, dict) or not isinstance(winfo.get("sha256"), str):
            raise IntegrityError(f"{label}: the manifest's weights entry is malformed")
        _refuse_unknown(label, "the weights entry", winfo, WEIGHTS_FIELDS)
        nbytes = winfo.get("nbytes")
        if nbytes is not None and (isinstance(nbytes, bool) or nbytes != len(data)):
            # the manifest must describe the blob it travels with, or an import keeps a lie
            raise IntegrityError(
                f"{label}: the manifest says the weights are {str(nbytes)[:20]} bytes, the file "
                f"holds {len(data)}"
            )
        what = f"weights in {label}"
        tensors = _tensors.check_manifest(winfo.get("tensors"), what=what)
        # decode refuses NaN/inf weights (and any mismatch) before anything is imported
        _tensors.decode(data, winfo["sha256"], tensors, what=what)
        weights = (data, winfo["sha256"], tensors)
    return {
        "option": option,
        "lineage": manifest["lineage"],
        "weights": weights,
        "sha256": checksum,
    }
