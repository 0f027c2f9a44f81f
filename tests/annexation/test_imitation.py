"""The imitation tool (annexation/imitation.py): what it refuses before any DAgger round."""

from __future__ import annotations

import pytest

from optlib.annexation.imitation import add_imitation_run
from optlib.core.errors import InvalidInputError
from optlib.library.store import OptionLibrary


def test_nothing_to_imitate_is_one_clear_error_and_no_run(tmp_path):
    # plank's whole recipe offered: no step is missing, so DAgger would have no label (before:
    # "ValueError: need at least one array to stack" from the demonstration's arrays)
    with OptionLibrary.open(tmp_path / "lib.db") as lib:
        with pytest.raises(InvalidInputError, match="nothing to imitate"):
            add_imitation_run(lib, "plank", ["get_wood", "use_workshop0"])
        assert lib.runs() == []
