"""Speed of the option store (``optlib bench library``): insert rate, open time, keys, ``get``.

Targets on the 2-core dev machines: all keys of an index (100k x 64) in at most 0.3 s, one
``get`` under 1 ms.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from optlib.core.errors import InvalidInputError
from optlib.core.progress import progress
from optlib.library.store import OptionLibrary

KEYS_TARGET_S = 0.3
GET_TARGET_MS = 1.0


def bench_library(
    n_options: int = 100_000,
    dim: int = 64,
    *,
    path: str | os.PathLike | None = None,
    batch: int = 1000,
    n_get: int = 10_000,
    repeats: int = 5,
    seed: int = 0,
) -> dict[str, Any]:
    """Fill a fresh library with ``n_options`` options and time the store's hot paths.

    Options are added with :meth:`OptionLibrary.add` (``batch`` per transaction, as an
    annexation or a stream step does); a further 200 are added one transaction each, and up
    to 2000 with a 16 KiB weights tensor (whose verified load is timed too). Keys of
    one index are then set for all options and loaded ``repeats`` times; ``get`` is timed on
    ``n_get`` random refs. Times are wall-clock seconds (best of ``repeats`` for loads).
    """
    if n_options < 1 or dim < 1 or batch < 1 or n_get < 1 or repeats < 1:
        raise InvalidInputError(
            "bench library needs positive --options, --dim, batch, gets, repeats"
        )
    rng = np.random.default_rng(seed)
    tmpdir = None
    if path is None:
        tmpdir = tempfile.TemporaryDirectory(prefix="optlib-bench-")
        path = Path(tmpdir.name) / "bench.db"
    path = Path(path)
    if path.exists():
        raise InvalidInputError(f"bench library writes a fresh file; {path} already exists")
    try:
        out: dict[str, Any] = {"options": n_options, "dim": dim, "batch": batch}
        with OptionLibrary.open(path) as lib:
            names = [f"opt_{i:06d}" for i in range(n_options)]
            t0 = time.perf_counter()
            bar = progress(total=n_options, desc="add")
            for start in range(0, n_options, batch):
                with lib.transaction():
                    for name in names[start : start + batch]:
                        lib.add(
                            name,
                            env="craftworld",
                            kind="neural",
                            tags=("bench",),
                            initiation={"any": True},
                            lineage={"task": "bench", "seed": seed},
                        )
                bar.update(min(batch, n_options - start))
            bar.close()
            t_add = time.perf_counter() - t0
            out["insert_rate_per_s"] = n_options / t_add
            out["insert_s"] = t_add

            n_single = min(200, n_options)
            t0 = time.perf_counter()
            for i in range(n_single):
                lib.add(names[i], env="craftworld", kind="neural")
            out["insert_rate_single_tx_per_s"] = n_single / (time.perf_counter() - t0)

            # Options with weights (a 64x64 float32 policy layer, 16 KiB), as annexation adds them.
            n_w = min(2000, n_options)
            w = {"pi.weight": rng.standard_normal((64, 64), dtype=np.float32)}
            t0 = time.perf_counter()
            for start in range(0, n_w, batch):
                with lib.transaction():
                    for i in range(start, min(start + batch, n_w)):
                        lib.add(f"w_{i:06d}", env="craftworld", kind="neural", weights=w)
            out["insert_rate_with_weights_per_s"] = n_w / (time.perf_counter() - t0)
            t0 = time.perf_counter()
            for i in range(min(1000, n_w)):
                lib.weights(f"w_{i:06d}")
            out["weights_load_ms"] = (time.perf_counter() - t0) / min(1000, n_w) * 1e3

            keys = rng.standard_normal((n_options, dim), dtype=np.float32)
            t0 = time.perf_counter()
            lib.set_keys("bench", {f"{n}@1": keys[i] for i, n in enumerate(names)})
            out["set_keys_s"] = time.perf_counter() - t0
        out["file_mb"] = path.stat().st_size / 2**20

        opens, loads = [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            lib = OptionLibrary.open(path)
            t1 = time.perf_counter()
            refs, mat = lib.keys("bench")
            t2 = time.perf_counter()
            lib.close()
            opens.append(t1 - t0)
            loads.append(t2 - t1)
        if mat.shape != (n_options, dim) or not np.array_equal(mat, keys):
            raise AssertionError("bench: keys read back differ from keys written")
        out["open_s"] = min(opens)
        out["keys_s"] = min(loads)
        out["keys_median_s"] = float(np.median(loads))

        with OptionLibrary.open(path) as lib:
            picks = rng.integers(0, n_options, size=n_get)
            refs = [names[i] if j % 2 else f"{names[i]}@1" for j, i in enumerate(picks)]
            lat = np.empty(n_get)
            for j, ref in enumerate(refs):
                t0 = time.perf_counter()
                lib.get(ref)
                lat[j] = time.perf_counter() - t0
        out["get_p50_ms"] = float(np.percentile(lat, 50) * 1e3)
        out["get_p99_ms"] = float(np.percentile(lat, 99) * 1e3)
        # The keys target is stated for 100k x 64; larger benches scale it linearly.
        keys_target = KEYS_TARGET_S * max(1.0, n_options * dim / (100_000 * 64))
        out["targets"] = {"keys_s": keys_target, "get_ms": GET_TARGET_MS}
        out["meets_targets"] = bool(
            out["keys_s"] <= keys_target and out["get_p50_ms"] < GET_TARGET_MS
        )
        return out
    finally:
        if tmpdir is not None:
            tmpdir.cleanup()
