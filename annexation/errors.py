"""Why a run cannot be annexed: :class:`AnnexError` and its :class:`DuplicateOptionError`
(raised by :func:`optlib.annexation.annex.annex` before anything is written)."""

from __future__ import annotations

from optlib.core.errors import OptlibError


class AnnexError(OptlibError):
    """The run cannot be annexed (no base network, duplicate, too unreliable...)."""


class DuplicateOptionError(AnnexError):
    """The packaged option behaves like one the library already has (use ``force``)."""
