"""Small timing helpers shared by the benchmarks: wall-clock timing of a call and a Markdown/JSON report."""

from __future__ import annotations

import json
import os
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["Comparison", "best_time", "mean_time", "environment", "markdown_table", "write_json"]


def _clock(kind: str) -> Callable[[], float]:
    """``wall`` (time.perf_counter) or ``cpu`` (time.process_time: this process's CPU time, all threads; far
    less sensitive than wall time to other jobs sharing the cores)."""
    if kind == "wall":
        return time.perf_counter
    if kind == "cpu":
        return time.process_time
    raise ValueError(f"unknown clock {kind!r}: expected 'wall' or 'cpu'")


def best_time(fn: Callable[[], object], repeat: int = 3, clock: str = "wall") -> float:
    """The fastest of ``repeat`` runs of ``fn()`` in seconds (the one least disturbed by load)."""
    now = _clock(clock)
    best = np.inf
    for _ in range(repeat):
        t0 = now()
        fn()
        best = min(best, now() - t0)
    return float(best)


def mean_time(fn: Callable[[int], object], number: int, warmup: int = 1, clock: str = "wall") -> float:
    """Mean seconds of ``fn(i)`` for i = 0 … number − 1, after ``warmup`` untimed ``fn(0)``."""
    now = _clock(clock)
    for _ in range(warmup):
        fn(0)
    t0 = now()
    for i in range(number):
        fn(i)
    return (now() - t0) / number


@dataclass(frozen=True)
class Comparison:
    """One fast-versus-reference measurement, per instance.

    Attributes
    ----------
    what : str
        The measured operation and its sizes.
    fast_s : float
        Seconds per instance of the fast (batched) solver.
    reference_s : float
        Seconds per instance of the reference (cvxpy) solver.
    target : float
        The speed-up the fast solver must reach.
    """

    what: str
    fast_s: float
    reference_s: float
    target: float

    @property
    def ratio(self) -> float:
        return self.reference_s / self.fast_s

    @property
    def passed(self) -> bool:
        return self.ratio >= self.target

    def record(self) -> dict[str, Any]:
        return {**asdict(self), "ratio": self.ratio, "passed": self.passed}


def _si(seconds: float) -> str:
    for unit, scale in (("s", 1.0), ("ms", 1e-3), ("µs", 1e-6)):
        if seconds >= scale:
            return f"{seconds / scale:.3g} {unit}"
    return f"{seconds / 1e-9:.3g} ns"


def markdown_table(rows: Sequence[Comparison]) -> str:
    """| what | fast / instance | cvxpy / instance | ratio | target | pass |"""
    lines = [
        "| what | fast / instance | cvxpy / instance | ratio | target | pass |",
        "|---|---:|---:|---:|---:|:---:|",
    ]
    for r in rows:
        verdict = "pass" if r.passed else "FAIL"
        times = f"{_si(r.fast_s)} | {_si(r.reference_s)}"
        lines.append(f"| {r.what} | {times} | {r.ratio:,.0f}× | {r.target:,.0f}× | {verdict} |")
    return "\n".join(lines)


def environment() -> dict[str, Any]:
    """Where the numbers come from: machine and library versions."""
    import scipy

    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }


def write_json(path: str | Path, rows: Sequence[Comparison], **extra: Any) -> None:
    """Write the comparisons, the environment and any extra fields to a JSON file."""
    payload = {"results": [r.record() for r in rows], "environment": environment(), **extra}
    Path(path).write_text(json.dumps(payload, indent=2) + "\n")
