"""Floors under a training rollout's time, measured beside ``optlib bench train``'s speeds.

* :func:`op_floor`: torch calls per rollout times the cheapest call (Python's dispatch alone);
* :func:`arithmetic_floor`: the multiply-adds of a rollout's products at this core's peak rate,
  and those products themselves replayed back to back through the same kernels;
* :func:`sqrt_on_zeros`: why the RMSprop step takes its square root through numpy.

A floor bounds what any faster code around the same products could reach: the docs compare
each with the time a target leaves for a rollout (docs/adaptation.md, "Speed").
"""

from __future__ import annotations

import time
from typing import Any

import torch

from optlib.adaptation.bench_agents import EXTENSIONS, HIERARCHICAL_OPTIONS, make_trainer


def op_floor(task: str, rollouts: int = 20) -> dict[str, float]:
    """Why the hierarchical agent cannot reach its target through torch's eager ops: torch calls
    that Python makes per rollout (counted by a ``TorchFunctionMode`` over ``rollouts`` rollouts
    of the default agent, after as many warm-up ones) and the cost of the cheapest such call
    (``a.add(b)`` on one-element tensors, best of 5 x 2,000, in CPU seconds: load on a shared
    machine does not inflate it), whose product is a floor on a rollout's time that no faster
    kernel lowers."""
    from torch.overrides import TorchFunctionMode

    class Count(TorchFunctionMode):
        calls = 0

        def __torch_function__(self, func, types, args=(), kwargs=None):  # type: ignore[override]
            Count.calls += 1
            return func(*args, **(kwargs or {}))

    per_rollout = 10 * 5
    trainer = make_trainer(
        task, 4 * rollouts * per_rollout, HIERARCHICAL_OPTIONS, "shaping", extra=EXTENSIONS
    )
    trainer.run(until=rollouts * per_rollout)
    with Count():
        trainer.run(until=2 * rollouts * per_rollout)
    a, b = torch.zeros(1), torch.zeros(1)
    best = float("inf")
    for _ in range(5):
        t0 = time.process_time()
        for _ in range(2000):
            a.add(b)
        best = min(best, (time.process_time() - t0) / 2000)
    calls = Count.calls / rollouts
    return {
        "torch_calls_per_rollout": calls,
        "us_per_cheapest_call": 1e6 * best,
        "floor_ms_per_rollout": 1e3 * best * calls,
    }


_PEAK_SIZES = (256, 512, 1024)

_NUMPY_PEAK = """
import sys, time
import numpy as np
best = 0.0
for s in map(int, sys.argv[1:]):
    a, b = np.ones((s, s), np.float32), np.ones((s, s), np.float32)
    for _ in range(10):
        t = time.process_time()
        a @ b
        best = max(best, s**3 / (time.process_time() - t))
print(best)
"""


def peak_macs_per_second(sizes: tuple[int, ...] = _PEAK_SIZES) -> dict[str, float]:
    """The fastest that one core of this machine multiplies float32 matrices, in multiply-adds
    per CPU second (other processes' time is not counted, but a shared host's slow spells still
    lower it: measure it in the same run as what it is compared with): square products of ``sizes``
    (large enough for the kernels' best rate), best of 10 each, through torch on one thread and
    through numpy's BLAS in a child process pinned to one thread (``OPENBLAS_NUM_THREADS=1``:
    this process's numpy may use every core)."""
    import os
    import subprocess
    import sys

    best_torch = 0.0
    for s in sizes:
        a, b = torch.ones(s, s), torch.ones(s, s)
        for _ in range(10):
            t = time.process_time()
            torch.mm(a, b)
            best_torch = max(best_torch, s**3 / (time.process_time() - t))
    one = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    env = {**os.environ, **one}
    out = subprocess.run(
        [sys.executable, "-c", _NUMPY_PEAK, *map(str, sizes)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    best_numpy = float(out.stdout.strip())
    return {
        "torch_one_thread": best_torch,
        "numpy_one_thread": best_numpy,
        "best": max(best_torch, best_numpy),
    }


def _replay(products: list[tuple[Any, tuple[Any, ...]]], rollouts: int = 2) -> float:
    """Seconds a rollout of recorded products takes run again back to back (best of 5)."""
    best = float("inf")
    for _ in range(5):  # the same products through the same kernels, nothing between them
        start = time.perf_counter()
        for fn, args in products:
            fn(*args)
        best = min(best, (time.perf_counter() - start) / rollouts)
    return best


def _copy(x: Any) -> Any:
    """A tensor's copy (None, an absent weight, as it is)."""
    return None if x is None else x.clone()


def arithmetic_floor(task: str, rollouts: int = 20) -> dict[str, float]:
    """Arithmetic's floor under the default hierarchical agent's time on one core: the
    multiply-adds of its matrix products per rollout (every dense product of the fused networks
    goes through ``adaptation.fused.mm``, every sparse first-layer sum through
    ``adaptation.sparse.FirstLayerBatch``, one add counted as one multiply-add; counted over
    ``rollouts`` rollouts after as many warm-up ones; the high level's two small torch passes a
    rollout, its actor on the last next observations and its critic on the self-imitation
    batch, are not counted, so the count is a lower bound) at the fastest rate this core
    multiplies (:func:`peak_macs_per_second`). Their quotient is a floor on a rollout's time
    that no faster code of the same products lowers; the flat agent's beside it.

    ``replay_ms_per_rollout``: two rollouts' products themselves, recorded with their operands
    and run again back to back through the same kernels (best of 5): the time those products
    take at their own shapes, with nothing between them but the loop (at these small shapes a
    kernel runs far below its peak rate)."""
    import optlib.adaptation.fused as fused
    import optlib.adaptation.fused_agent as fused_agent
    from optlib.adaptation.sparse import FirstLayerBatch

    per_rollout = 10 * 5
    counted = {"macs": 0, "adds": 0}
    plain, plain_sum = fused.mm, FirstLayerBatch._sum
    recorded: list[tuple[Any, tuple[Any, ...]]] | None = None  # the products, to replay

    def counting_mm(a, b):
        counted["macs"] += a.shape[0] * a.shape[1] * b.shape[1]
        if recorded is not None:
            recorded.append((plain, (a.copy(), b.copy())))
        return plain(a, b)

    def counting_sum(bags, table):
        counted["adds"] += bags[0].numel() * table.shape[1]
        if recorded is not None:
            recorded.append((plain_sum, (tuple(_copy(x) for x in bags), table.copy())))
        return plain_sum(bags, table)

    def macs(options: list[str], reward: str, extra: dict[str, Any] | None, **kw: Any) -> dict:
        nonlocal recorded
        trainer = make_trainer(task, 5 * rollouts * per_rollout, options, reward, extra=extra, **kw)
        trainer.run(until=rollouts * per_rollout)
        counted.update(macs=0, adds=0)
        fused.mm = fused_agent.mm = counting_mm
        FirstLayerBatch._sum = staticmethod(counting_sum)
        try:
            trainer.run(until=2 * rollouts * per_rollout)
            recorded = []  # two more rollouts, their products kept (not counted)
            trainer.run(until=2 * rollouts * per_rollout + 2 * per_rollout)
        finally:
            fused.mm = fused_agent.mm = plain
            FirstLayerBatch._sum = staticmethod(plain_sum)
        return {k: v / rollouts for k, v in counted.items()}

    hierarchical = macs(HIERARCHICAL_OPTIONS, "shaping", EXTENSIONS)
    products, recorded = recorded or [], None
    flat = macs([], "true", None, batched=True)
    flat_products, recorded = recorded or [], None
    peak = peak_macs_per_second()
    total, flat_total = sum(hierarchical.values()), sum(flat.values())
    replay, flat_replay = _replay(products), _replay(flat_products)
    return {
        "replay_products_per_rollout": len(products) / 2,
        "flat_replay_ms_per_rollout": 1e3 * flat_replay,
        "replay_ms_per_rollout": 1e3 * replay,
        "macs_per_rollout": total,
        "sparse_adds_per_rollout": hierarchical["adds"],
        "flat_macs_per_rollout": flat_total,
        "peak_macs_per_second": peak["best"],
        "peak_torch_one_thread": peak["torch_one_thread"],
        "peak_numpy_one_thread": peak["numpy_one_thread"],
        "floor_ms_per_rollout": 1e3 * total / peak["best"],
        "flat_floor_ms_per_rollout": 1e3 * flat_total / peak["best"],
    }


def sqrt_on_zeros(n: int = 2091 * 64, repeats: int = 200) -> dict[str, float]:
    """Why ``adaptation.optim.RMSprop`` takes its square root through numpy: microseconds per
    square root of a first layer's worth of RMSprop averages, best of ``repeats``."""
    import numpy as np

    def best(f) -> float:
        out = float("inf")
        for _ in range(repeats):
            t0 = time.perf_counter()
            f()
            out = min(out, time.perf_counter() - t0)
        return 1e6 * out

    zeros = torch.zeros(n)
    values = torch.rand(n, generator=torch.Generator().manual_seed(0))
    return {
        "values": n,
        "torch_sqrt_zeros_us": best(lambda: torch.sqrt(zeros)),
        "torch_sqrt_random_us": best(lambda: torch.sqrt(values)),
        "numpy_sqrt_zeros_us": best(lambda: np.sqrt(zeros.numpy())),
    }
