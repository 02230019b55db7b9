"""The state of a sweep's runs, read from their folders: the file names, :class:`RunState` and the JSON records.

A run is *done* when ``DONE.json`` exists, *failed* when ``FAILED.json`` exists, *interrupted* when an attempt
started but left neither (the sweep or its worker stopped mid-run), and *pending* otherwise. The attempts of a run
are its ``attempt-<k>`` folders that started (``STARTED.json``) or recorded a failure. The layout of a sweep folder
is in :mod:`deep.sweep.runner`; the folders are the truth, and every record is written atomically.
"""

from __future__ import annotations

import datetime as dt
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from are_ref.io import write_atomic
from deep.sweep.config import SweepConfig

__all__ = [
    "ATTEMPT_PREFIX",
    "DONE",
    "FAILED",
    "LOG",
    "PARAMS",
    "RESERVED",
    "STARTED",
    "WORK",
    "RunState",
    "Status",
    "attempt_dirs",
    "counted",
    "json_safe",
    "log_tail",
    "now",
    "one_line",
    "read_json",
    "run_state",
    "sweep_states",
    "write_json",
]

DONE = "DONE.json"
FAILED = "FAILED.json"
PARAMS = "params.json"
STARTED = "STARTED.json"
LOG = "log.txt"
WORK = "work"
ATTEMPT_PREFIX = "attempt-"
#: Names a run function may not write (the engine's own records).
RESERVED = (DONE, FAILED, PARAMS, STARTED, LOG)
Status = Literal["pending", "done", "failed", "interrupted"]


@dataclass(frozen=True)
class RunState:
    """Where one run stands, read from its folder.

    ``attempts`` counts started attempts; ``kind`` is ``"exception"`` (the run function raised),
    ``"worker_died"`` (the process running it ended: crash, kill, OOM, lost node) or ``"interrupted"``;
    ``error`` is one line naming the error, ``next_attempt`` the attempt number a retry would get.
    """

    run_id: str
    status: Status
    attempts: int
    next_attempt: int
    kind: str | None = None
    error: str | None = None

    def describe(self, cap: int | None = None) -> str:
        """One line for the failure list: id, attempts (of the cap), kind and error."""
        if self.status == "pending":
            return f"{self.run_id}: not started"
        tries = f"{self.attempts}/{cap}" if cap is not None else str(self.attempts)
        capped = " (retry cap reached)" if cap is not None and self.attempts >= cap else ""
        return f"{self.run_id}: attempts {tries}{capped}; {self.kind}: {self.error}"


def now() -> str:
    """The current UTC time, ISO 8601 to the second (the engine's timestamps)."""
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")


def write_json(path: Path, data: Mapping[str, Any]) -> None:
    """``data`` as indented JSON in ``path``, written atomically (a reader sees the old file or the new one)."""
    write_atomic(path, json.dumps(data, indent=2, sort_keys=False, default=str) + "\n")


def read_json(path: Path) -> dict[str, Any] | None:
    """The JSON object in ``path``, or None when it is missing, unreadable or not an object."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def attempt_dirs(run_dir: Path) -> list[tuple[int, Path]]:
    """The ``attempt-<k>`` folders of a run as (k, path), by k."""
    out = []
    if run_dir.is_dir():
        for p in run_dir.iterdir():
            if p.is_dir() and p.name.startswith(ATTEMPT_PREFIX) and p.name[len(ATTEMPT_PREFIX) :].isdigit():
                out.append((int(p.name[len(ATTEMPT_PREFIX) :]), p))
    return sorted(out)


def counted(attempt_dir: Path) -> bool:
    """Whether an attempt counts against the retry cap: it started, or recorded a failure."""
    return (attempt_dir / STARTED).exists() or (attempt_dir / FAILED).exists()


def one_line(text: str, limit: int = 300) -> str:
    """``text`` on one line, whitespace collapsed, cut to ``limit`` characters."""
    line = " ".join(str(text).split())
    return line if len(line) <= limit else line[: limit - 1] + "…"


def run_state(run_dir: Path) -> RunState:
    """The state of the run in ``run_dir`` (see the module docstring)."""
    attempts = attempt_dirs(run_dir)
    started = [k for k, p in attempts if counted(p)]
    n = len(started)
    last = attempts[-1][0] if attempts else 0
    next_attempt = last + 1 if (not attempts or counted(attempts[-1][1])) else last
    rid = run_dir.name
    if (run_dir / DONE).exists():
        return RunState(rid, "done", n, next_attempt)
    failed = read_json(run_dir / FAILED) if (run_dir / FAILED).exists() else None
    if failed is not None:
        err = f"{failed.get('error_type', 'Error')}: {failed.get('error', '')}"
        kind = str(failed.get("kind", "exception"))
        status: Status = "interrupted" if kind == "interrupted" else "failed"
        return RunState(rid, status, n, next_attempt, kind, one_line(err))
    if (run_dir / FAILED).exists():
        return RunState(rid, "failed", n, next_attempt, "exception", "FAILED.json is unreadable")
    if n:
        return RunState(
            rid,
            "interrupted",
            n,
            next_attempt,
            "interrupted",
            f"attempt {started[-1]} left neither DONE.json nor FAILED.json (the sweep or its worker stopped mid-run)",
        )
    return RunState(rid, "pending", 0, next_attempt)


def sweep_states(sweep_dir: Path, config: SweepConfig | None = None) -> list[RunState]:
    """States of the runs of ``config`` (or of every run folder under ``sweep_dir/runs`` without one)."""
    runs_dir = Path(sweep_dir) / "runs"
    if config is not None:
        return [run_state(runs_dir / r.run_id) for r in config.runs]
    if not runs_dir.is_dir():
        return []
    return [run_state(p) for p in sorted(runs_dir.iterdir()) if p.is_dir()]


def log_tail(path: Path, lines: int = 20) -> list[str]:
    """The last ``lines`` lines of a log file ([] when it cannot be read)."""
    try:
        return path.read_text(encoding="utf-8", errors="replace").splitlines()[-lines:]
    except OSError:
        return []


def json_safe(value: Any) -> Any:
    """``value`` as plain JSON data (what a record will read back; unknown types become strings)."""
    return json.loads(json.dumps(value, default=str))
