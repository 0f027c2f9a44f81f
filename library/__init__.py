"""The option store: a SQLite library of options, their weights, keys, lineage and runs.

>>> from optlib.library import OptionLibrary
>>> with OptionLibrary.open("optlib.db") as lib:
...     rec = lib.add("get_wood", env="craftworld", kind="scripted")
"""

from optlib.library.builtins import register_options
from optlib.library.errors import LibraryFileError, ReadOnlyError, SchemaVersionError
from optlib.library.schema import OPTION_KINDS, RUN_STATUSES, SCHEMA_VERSION
from optlib.library.store import OptionLibrary, OptionRecord, RunRecord, check_name, parse_ref

__all__ = [
    "OPTION_KINDS",
    "RUN_STATUSES",
    "SCHEMA_VERSION",
    "LibraryFileError",
    "OptionLibrary",
    "OptionRecord",
    "ReadOnlyError",
    "RunRecord",
    "SchemaVersionError",
    "check_name",
    "parse_ref",
    "register_options",
]
