"""README's Python quickstart runs as written: its ```python block, in a fresh folder, with the
corridor example installed (as the README says) into a temporary folder on PYTHONPATH."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def quickstart_code() -> str:
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## Python quickstart", 1)[1].split("\n## ", 1)[0]
    (code,) = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    return code


def test_the_quickstart_is_short():
    lines = [ln for ln in quickstart_code().splitlines() if ln.strip()]
    assert len(lines) <= 10


@pytest.mark.slow(seconds=8)
def test_the_quickstart_runs(tmp_path):
    src, site, work = tmp_path / "src", tmp_path / "site", tmp_path / "work"
    shutil.copytree(ROOT / "examples" / "corridor", src)  # the build writes beside its source
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation"]
        + ["--target", str(site), str(src)],
        check=True,
        capture_output=True,
        timeout=300,
    )
    work.mkdir()
    env = {**os.environ, "PYTHONPATH": str(site), "OPTLIB_QUIET": "1"}
    p = subprocess.run(
        [sys.executable, "-c", quickstart_code()],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert p.returncode == 0, p.stderr
    out = p.stdout.strip().splitlines()
    assert (
        out[0] == "['craftworld', 'kitchen', 'minigrid', 'corridor']"
    )  # minigrid: the extra make setup installs
    assert "get_key" in out[1] and "open_door" in out[1]
    assert float(out[2]) >= 0.9
    assert out[3] == "open_door@2"
    assert (work / "lib.db").is_file()
