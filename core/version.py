"""The code version recorded in lineage, runs and checkpoints."""

from __future__ import annotations

import functools
import subprocess
from importlib import metadata
from pathlib import Path


@functools.cache
def package_version() -> str:
    try:
        return metadata.version("optlib")
    except metadata.PackageNotFoundError:  # running from a source tree without install
        return "0+unknown"


@functools.cache
def code_version() -> str:
    """``<package version>+g<commit>`` when run from a git checkout, else the package version."""
    root = Path(__file__).resolve().parent.parent
    try:
        out = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            timeout=2,
            check=True,
        )
        return f"{package_version()}+g{out.stdout.strip()}"
    except (OSError, subprocess.SubprocessError):
        return package_version()


def versions() -> dict[str, str]:
    """Versions of optlib and the libraries whose behaviour a result depends on."""
    import gymnasium
    import numpy
    import torch

    return {
        "optlib": code_version(),
        "torch": torch.__version__,
        "numpy": numpy.__version__,
        "gymnasium": gymnasium.__version__,
    }
