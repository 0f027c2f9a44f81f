"""One instruction set for the numeric libraries, so that a seed's result is the same on every x86
machine we run on (AMD with AVX2 only, Intel with AVX-512).

torch, MKL, oneDNN, OpenBLAS and numpy each pick their kernels for the CPU they find, and an
AVX-512 kernel sums in another order than an AVX2 one. A training run amplifies those last-bit
differences: the corridor plugin's stream annexed its door option on an AVX-512 machine and
refused it on an AVX2 one (docs/architecture.md, "Same seed, same result"). :func:`pin_isa`
caps every library at AVX2, the set both machines have, through their own environment
variables. They are read when each library loads, so it runs before numpy or torch is imported:
``import optlib`` (and so every ``optlib`` command) calls it first. A variable the user has set
is kept; ``OPTLIB_NATIVE_ISA=1`` leaves every library on its own choice (faster on AVX-512,
not reproducible across machines).
"""

from __future__ import annotations

import os

PINNED: dict[str, str] = {
    "ATEN_CPU_CAPABILITY": "avx2",  # torch's vectorised elementwise kernels
    "MKL_CBWR": "AVX2",  # MKL's conditional numerical reproducibility (torch's BLAS)
    "ONEDNN_MAX_CPU_ISA": "AVX2",  # oneDNN (torch's mkldnn kernels)
    "OPENBLAS_CORETYPE": "Haswell",  # numpy's OpenBLAS (its AVX2 kernels)
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",  # numpy's own SIMD dispatch
}
"""The variable of each library and the AVX2 setting it gets."""

NUMPY_GROUPS_SINCE = (2, 4)
"""numpy names its AVX-512 dispatch groups ``X86_V4 ...`` from 2.4 on (checked with 2.4.6);
an older numpy has other names, so its own dispatch is left alone there."""


def _numpy_has_groups() -> bool:
    from importlib.metadata import PackageNotFoundError, version

    try:  # the installed version, without importing numpy (that would load it too early)
        major, minor = (int(x) for x in version("numpy").split(".")[:2])
    except (PackageNotFoundError, ValueError):
        return False
    return (major, minor) >= NUMPY_GROUPS_SINCE


def pin_isa(environ: dict[str, str] | None = None) -> dict[str, str]:
    """Set each :data:`PINNED` variable that is not set yet (unless ``OPTLIB_NATIVE_ISA=1``);
    returns the ones it set. Effective only before numpy and torch are loaded."""
    env = os.environ if environ is None else environ
    if env.get("OPTLIB_NATIVE_ISA") == "1":
        return {}
    skip = set() if _numpy_has_groups() else {"NPY_DISABLE_CPU_FEATURES"}
    set_now = {k: v for k, v in PINNED.items() if k not in env and k not in skip}
    env.update(set_now)
    return set_now
