"""The wheel carries every module and data file: pyproject.toml's package list is complete.

Why: the tests import optlib from the checkout (an editable install), where a folder missing
from ``[tool.setuptools] packages`` or a data file no ``package-data`` glob names still loads.
Only a user's ``pip install optlib`` would find it missing, so the list is checked here
against the folders themselves.
"""

from __future__ import annotations

import fnmatch
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SKIP = {"__pycache__"}


def _setuptools() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def _files(folder: Path) -> list[Path]:
    """The files directly in ``folder`` that a wheel should carry."""
    return [p for p in folder.iterdir() if p.is_file() and p.suffix != ".pyc"]


def _folders() -> dict[Path, str]:
    """Every folder under a package root that holds files, by the package name it must have."""
    dirs = _setuptools()["package-dir"]
    out: dict[Path, str] = {}
    for name, rel in dirs.items():
        base = ROOT / rel
        for folder in [base, *(p for p in base.rglob("*") if p.is_dir())]:
            if SKIP & set(folder.relative_to(ROOT).parts) or not _files(folder):
                continue
            sub = folder.relative_to(base).parts
            out.setdefault(folder, ".".join([name, *sub]))
    return out


def test_every_folder_with_files_is_a_listed_package() -> None:
    cfg = _setuptools()
    listed, dirs = set(cfg["packages"]), cfg["package-dir"]
    for folder, name in _folders().items():
        assert name in listed, f"{folder.relative_to(ROOT)} is not in packages as {name}"
        assert ROOT / dirs[name] == folder, f"package-dir of {name} is not {folder}"


def test_every_data_file_matches_a_package_data_glob() -> None:
    data = _setuptools()["package-data"]
    for folder, name in _folders().items():
        globs = [*data.get("*", []), *data.get(name, [])]
        for f in _files(folder):
            if f.suffix == ".py":
                continue
            assert any(fnmatch.fnmatch(f.name, g) for g in globs), (
                f"{f.relative_to(ROOT)} matches no package-data glob of {name}"
            )


def test_the_shipped_streams_are_data_of_a_listed_package() -> None:
    # the check above must see them: `optlib stream NAME` reads them from the install
    folders = _folders()
    assert folders[ROOT / "streams" / "data"] == "optlib.streams.data"
    assert len(list((ROOT / "streams" / "data").glob("*.toml"))) >= 8
