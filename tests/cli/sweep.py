"""The harness that both bad-input sweeps share (tests/cli/test_bad_input_*.py).

A sweep is a dict of classes, each a list of cases. Each class runs in a child process (the test
file run as a script, which prints one ``CASE [outcome, detail]`` line per case) under a
deadline, so a hang or a crash in one class cannot take the others with it; the outcomes are
tallied into :class:`Counts`.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from collections.abc import Callable
from dataclasses import asdict, dataclass, field


class Hang(BaseException):
    """Raised by SIGALRM in a case that ran past its deadline (not an ``Exception``: no
    ``except Exception`` on the way up may swallow it)."""


def load_stretch() -> float:
    """How much slower than idle this machine runs now: the load per core, at least 1. A
    case's deadline is a hang detector, not a timing; on a shared 2-core machine at load 6 a
    case takes about 3x its idle time, and a fixed deadline then calls a slow case a hang."""
    try:
        load = os.getloadavg()[0]
    except OSError:  # no load average on this system
        return 1.0
    return max(1.0, load / (os.cpu_count() or 1))


@dataclass
class Counts:
    tried: int = 0
    clean_exit_2: int = 0
    tracebacks: int = 0
    hangs: int = 0
    accepted: int = 0
    """Exit 0 where a refusal was due."""
    other: int = 0
    """Another exit status, or a refusal that is not one line."""
    wrote: int = 0
    """Refusals that changed the case's files anyway (or failed the case's own check)."""
    ok: int = 0
    """Cases expecting exit 0 (controls, reads of a partly damaged file) that got it."""
    skipped: int = 0
    """Cases this system cannot set up (device nodes where root may not mknod)."""
    failures: list[str] = field(default_factory=list)

    def add(self, other: Counts) -> None:
        for k, v in asdict(other).items():
            if k == "failures":
                self.failures += v
            else:
                setattr(self, k, getattr(self, k) + v)

    def summary(self, name: str = "sweep") -> str:
        return (
            f"{name}: tried {self.tried}, clean exit 2 {self.clean_exit_2}, tracebacks "
            f"{self.tracebacks}, hangs {self.hangs}, accepted {self.accepted}, other "
            f"{self.other}, wrote on refusal {self.wrote}, exit 0 as due {self.ok}"
            + (f", skipped {self.skipped}" if self.skipped else "")
        )


_KEY = {
    "clean": "clean_exit_2",
    "traceback": "tracebacks",
    "hang": "hangs",
    "accepted": "accepted",
    "other": "other",
    "wrote": "wrote",
    "ok": "ok",
    "failed": "other",  # an expected exit 0 that did not come
    "skipped": "skipped",
}


def tally(outcomes: list[tuple[str, str]], expected: int, killed: bool = False) -> Counts:
    """The counts of one class's ``(outcome, detail)`` list (``expected`` cases were due)."""
    c = Counts(tried=expected)
    for outcome, detail in outcomes:
        setattr(c, _KEY[outcome], getattr(c, _KEY[outcome]) + 1)
        if outcome not in ("clean", "ok", "skipped"):
            c.failures.append(f"{outcome}: {detail}")
    missing = expected - len(outcomes)
    if missing and killed:  # the child ran past its deadline before reporting these
        c.hangs += missing
        c.failures.append(f"hang: the child was killed after {len(outcomes)} of {expected} cases")
    elif missing:  # the child died (a traceback outside any case's handler)
        c.tracebacks += missing
    return c


def sweep_class(script: str, name: str, cases: int, limit: float) -> Counts:
    """Run class ``name`` (``cases`` cases) as ``python script name`` within ``limit`` s."""
    env = {k: v for k, v in os.environ.items() if k != "OPTLIB_DB"}
    proc = subprocess.Popen(
        [sys.executable, script, name],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        start_new_session=True,  # its own process group: a timeout ends it with its workers
    )
    killed = False
    try:
        stdout, stderr = proc.communicate(timeout=limit * load_stretch())
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        stdout, stderr = proc.communicate()
        killed = True
    outcomes = [
        tuple(json.loads(line[5:])) for line in stdout.splitlines() if line.startswith("CASE ")
    ]
    counts = tally(outcomes, cases, killed)  # type: ignore[arg-type]
    if not killed and len(outcomes) < cases:
        counts.failures.append(f"child exited {proc.returncode}: {stderr[-2000:]}")
    return counts


def run_sweep(classes: list[str], sweep: Callable[[str], Counts]) -> dict[str, Counts]:
    """Counts per class (``sweep(name)``) and ``"total"`` (the controls are counted apart)."""
    out: dict[str, Counts] = {}
    total = Counts()
    for name in classes:
        out[name] = sweep(name)
        if name != "controls":
            total.add(out[name])
    out["total"] = total
    return out
