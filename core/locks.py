"""An exclusive lock on a run's folder, so that two processes never write one run.

Why: a run's folder holds its checkpoint, log and event files, rewritten as it goes; a second
command given the same ``--out`` (or a stream's folder) would interleave its writes with the
first's and leave a checkpoint that neither run made. The folder itself is locked (``flock`` on
its descriptor): no lock file is left behind, and the lock goes when the process does, however
it ends.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

from optlib.core.errors import InvalidInputError

try:
    import fcntl
except ImportError:  # not POSIX (Windows): no advisory locks; runs are not guarded there
    fcntl = None  # type: ignore[assignment]


@contextlib.contextmanager
def folder_lock(folder: str | Path | None) -> Iterator[None]:
    """Hold an exclusive lock on ``folder`` for the block (None: no folder, no lock).

    The folder is created if missing, and removed again if the block fails while it is still
    empty (nothing half-made is left). A folder that another process holds is an
    :class:`InvalidInputError` naming it, raised before anything in it is read or written.
    """
    if folder is None:
        yield
        return
    folder = Path(folder)
    made = not folder.exists()
    folder.mkdir(parents=True, exist_ok=True)
    fd = os.open(folder, os.O_RDONLY)
    try:
        if fcntl is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise InvalidInputError(
                    f"{folder} is in use by another run (wait for it to end, or give another "
                    "folder)"
                ) from None
            except OSError:  # a file system without locks (some network mounts): unguarded
                pass
        try:
            yield
        except BaseException:
            if made and not any(folder.iterdir()):
                folder.rmdir()
            raise
    finally:
        os.close(fd)  # closing the descriptor releases the lock
