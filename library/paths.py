"""Checks of a path before optlib opens or writes it: each problem is one line, never a hang.

``open()`` of a FIFO blocks until a writer appears, ``Path.exists()`` raises on a name longer
than the filesystem allows, ``Path.resolve()`` raises on a symlink loop: so every path the
library opens (the library file, an export to read or write) is first looked at with
``os.stat`` here, and anything but a regular file (or a new name in an existing folder) is
refused with an :class:`~optlib.core.errors.OptlibError` naming it.
"""

from __future__ import annotations

import errno
import os
import stat

from optlib.core.errors import OptlibError


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def _reason(exc: OSError) -> str:
    return {
        errno.ENAMETOOLONG: "the name is longer than the filesystem allows",
        errno.ELOOP: "too many levels of symbolic links (a symlink loop)",
        errno.ENOTDIR: "a part of the path is not a folder",
        errno.EACCES: "permission denied",
        errno.EPERM: "permission denied",
    }.get(exc.errno or 0, exc.strerror or str(exc))


def check_text(path: str | os.PathLike, what: str, error: type[OptlibError]) -> str:
    """``path`` as text; refuses an empty path and one holding a NUL byte."""
    try:
        s = os.fspath(path)
    except TypeError:
        raise error(f"{what} must be a path, got {type(path).__name__}") from None
    if isinstance(s, bytes):
        s = os.fsdecode(s)
    if not s:
        raise error(f"{what} is an empty path")
    if "\x00" in s:
        raise error(f"{what} {s!r} contains a NUL byte")
    return s


def stat_path(
    path: str | os.PathLike, what: str, error: type[OptlibError]
) -> os.stat_result | None:
    """``os.stat(path)`` (following symlinks), or None when nothing is there.

    Raises ``error`` (one line) for a path that cannot be looked at: too long, a symlink loop,
    a file used as a folder, no permission, or a dangling symbolic link.
    """
    s = check_text(path, what, error)
    try:
        return os.stat(s)
    except FileNotFoundError:
        if os.path.islink(s):
            raise error(f"{what} {s} is a dangling symbolic link") from None
        return None
    except (OSError, ValueError) as exc:
        reason = _reason(exc) if isinstance(exc, OSError) else str(exc)
        raise error(f"{what} {s}: {reason}") from None


def require_regular(st: os.stat_result, path: str | os.PathLike, what: str, error: type) -> None:
    """Refuse anything but a regular file (a directory, FIFO, device or socket)."""
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{what} {os.fspath(path)} is {_kind(st.st_mode)}, not a regular file")


def check_new_or_regular(
    path: str | os.PathLike, what: str, error: type[OptlibError]
) -> os.stat_result | None:
    """A path to write: a new name in an existing, writable folder, or an existing regular file.

    Returns the stat of the existing file (None for a new one). A symbolic link as the last
    part of the path is refused: replacing it would replace the link, not the file.
    """
    s = check_text(path, what, error)
    try:
        lst = os.lstat(s)
    except FileNotFoundError:
        lst = None
    except OSError as exc:
        raise error(f"{what} {s}: {_reason(exc)}") from None
    if lst is not None and stat.S_ISLNK(lst.st_mode):
        raise error(f"{what} {s} is a symbolic link; give the path of the file itself")
    if lst is not None:
        require_regular(lst, s, what, error)
    folder = os.path.dirname(os.path.abspath(s))
    fst = stat_path(folder, f"folder of {what}", error)
    if fst is None:
        raise error(f"cannot write {what} {s}: folder {folder} does not exist")
    if not stat.S_ISDIR(fst.st_mode):
        raise error(f"cannot write {what} {s}: {folder} is not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise error(f"cannot write {what} {s}: no permission to write in {folder}")
    return lst
