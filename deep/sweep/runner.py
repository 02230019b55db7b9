"""Run a sweep: one Ray task per training run, each writing its results atomically into its own folder.

Layout of a sweep folder ``OUT`` (everything the engine writes; nothing goes to ``~/ray_results``: it uses Ray
core tasks only, no Tune or Train)::

    OUT/sweep.json                 the expanded config (name, source text, every run's id and parameters)
    OUT/summary.json               the state of every run after the last invocation (the run folders are the truth)
    OUT/ray_tmp/                   Ray's session files for a local Ray (or a symlink to /tmp/ray-<hash>, see below)
    OUT/runs/<run_id>/params.json  the run's record (id, parameters, resources), written before its first attempt
    OUT/runs/<run_id>/attempt-<k>/ the k-th attempt: STARTED.json (host, pid, time), log.txt (the run's stdout and
                                   stderr), FAILED.json if it failed, partial/ (what it left, see below)
    OUT/runs/<run_id>/work/        the run function's folder while the run is not done
    OUT/runs/<run_id>/...          the run function's outputs, moved up from work/ when it returned
    OUT/runs/<run_id>/DONE.json    written last (tmp + os.replace): attempt, timings, the run's summary
    OUT/runs/<run_id>/FAILED.json  the latest failure (kind, error, traceback, log tail)

A run is *done* when ``DONE.json`` exists, *failed* when ``FAILED.json`` exists, *interrupted* when an attempt
started but left neither (the sweep or its worker stopped mid-run), and *pending* otherwise. Its outputs appear
in its folder only once it succeeded. The attempts of a run are its ``attempt-<k>`` folders that started
(``STARTED.json``) or recorded a failure; a run gets at most ``1 + max_retries`` of them over all invocations.
Within one invocation a run whose worker died (a crash, OOM kill, lost node) is retried at once while under the
cap; a run whose function raised is not (the error is usually deterministic): ``--resume`` retries it, after
skipping every done run.

The run function
----------------
A run is ``run_fn(params: dict, run_dir: Path) -> Mapping`` (its final summary, JSON-serialisable); it writes
its outputs (``metrics.csv``, ...) into ``run_dir`` (the run's ``work/``). It may have

- a ``check(params)`` method, called in the driver for every run before anything starts, that raises ValueError
  on parameters it cannot take;
- an attribute ``resumable = True``: a retry then finds in ``work/`` what the failed attempt left there (to
  continue from its checkpoint). Otherwise that is moved to the failed attempt's ``partial/`` first.

The default, :data:`deep.sweep.runfns.train_run`, calls ``deep.train.train(TrainConfig(...))`` (imported lazily)
and resumes from deep.train's checkpoint; :data:`deep.sweep.runfns.decomposition_run` runs the decomposition
analysis of §4.4.

Local Ray and its socket paths
------------------------------
With no address the engine starts a local Ray with the machine's cores (``RAY_AUTH_MODE=disabled``), keeping its
files in ``OUT/ray_tmp``. Ray puts Unix sockets at ``<temp>/session_<date>_<usec>_<pid>/sockets/plasma_store``
and a socket path may not exceed 107 bytes (103 on macOS); the session part takes up to 67, so when ``OUT/ray_tmp``
is longer than 40 bytes (36 on macOS) the engine uses ``/tmp/ray-<sha1(OUT)[:12]>`` instead and leaves a symlink
``OUT/ray_tmp`` pointing to it. A Ray already initialised in the process (a notebook, the tests) is reused and
left running. With ``--address`` (``auto`` or ``ray://host:port``) the cluster's nodes need the project
installed and ``OUT`` on a filesystem they all share.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as dt
import fcntl
import hashlib
import importlib
import json
import logging
import os
import shutil
import socket
import sys
import time
import traceback
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol

from are_ref.demo import write_atomic
from deep.sweep.config import RunSpec, SweepConfig

__all__ = [
    "DONE",
    "FAILED",
    "PARAMS",
    "STARTED",
    "WORK",
    "RunFn",
    "RunState",
    "SweepResult",
    "execute_run",
    "ray_temp_dir",
    "resolve_run_fn",
    "run_state",
    "run_sweep",
    "sweep_states",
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
#: Bytes of a Ray socket path after the temp dir: "/session_" + date (19) + "_" + usec (6) + "_" + pid (≤ 7)
#: + "/sockets/" + "plasma_store" + ".NN" (Ray's counter when the name is taken).
RAY_SOCKET_SUFFIX = 67

Status = Literal["pending", "done", "failed", "interrupted"]


class RunFn(Protocol):
    """``run_fn(params, run_dir) -> summary``, optionally with ``check(params)`` and ``resumable``; see the module
    docstring."""

    def __call__(self, params: dict[str, Any], run_dir: Path, /) -> Mapping[str, Any] | None: ...


# --------------------------------------------------------------------------------------------------------------
# records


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


@dataclass(frozen=True)
class SweepResult:
    """What an invocation of :func:`run_sweep` did.

    ``done`` holds every run done at the end (``skipped`` those that were done before it started), ``ran`` the
    runs it attempted, ``failed`` the states of runs not done at the end (``gave_up`` those at the retry cap),
    ``interrupted`` whether it was stopped (Ctrl-C) before finishing.
    """

    sweep_dir: Path
    total: int
    done: tuple[str, ...]
    skipped: tuple[str, ...]
    ran: tuple[str, ...]
    failed: tuple[RunState, ...]
    gave_up: tuple[str, ...]
    max_attempts: int
    interrupted: bool = False

    @property
    def ok(self) -> bool:
        """Every run of the sweep is done."""
        return len(self.done) == self.total and not self.interrupted

    def describe(self) -> str:
        """The end-of-sweep report: counts, then one line per failed run with its reason."""
        lines = [
            f"{len(self.done)}/{self.total} runs done ({len(self.skipped)} already done before, {len(self.ran)} run"
            f" now), {len(self.failed)} not done" + (" — interrupted" if self.interrupted else "")
        ]
        if self.failed:
            lines.append("runs not done:")
            lines += ["  " + s.describe(self.max_attempts) for s in self.failed]
            retry = [s for s in self.failed if s.attempts < self.max_attempts]
            if retry:
                lines.append(f"{len(retry)} can be retried with --resume (sweep folder {self.sweep_dir})")
        return "\n".join(lines)


# --------------------------------------------------------------------------------------------------------------
# files


def _now() -> str:
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")


def _write_json(path: Path, data: Mapping[str, Any]) -> None:
    write_atomic(path, json.dumps(data, indent=2, sort_keys=False, default=str) + "\n")


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _attempt_dirs(run_dir: Path) -> list[tuple[int, Path]]:
    out = []
    if run_dir.is_dir():
        for p in run_dir.iterdir():
            if p.is_dir() and p.name.startswith(ATTEMPT_PREFIX) and p.name[len(ATTEMPT_PREFIX) :].isdigit():
                out.append((int(p.name[len(ATTEMPT_PREFIX) :]), p))
    return sorted(out)


def _counted(attempt_dir: Path) -> bool:
    return (attempt_dir / STARTED).exists() or (attempt_dir / FAILED).exists()


def _one_line(text: str, limit: int = 300) -> str:
    line = " ".join(str(text).split())
    return line if len(line) <= limit else line[: limit - 1] + "…"


def run_state(run_dir: Path) -> RunState:
    """The state of the run in ``run_dir`` (see the module docstring)."""
    attempts = _attempt_dirs(run_dir)
    counted = [k for k, p in attempts if _counted(p)]
    n = len(counted)
    last = attempts[-1][0] if attempts else 0
    next_attempt = last + 1 if (not attempts or _counted(attempts[-1][1])) else last
    rid = run_dir.name
    if (run_dir / DONE).exists():
        return RunState(rid, "done", n, next_attempt)
    failed = _read_json(run_dir / FAILED) if (run_dir / FAILED).exists() else None
    if failed is not None:
        err = f"{failed.get('error_type', 'Error')}: {failed.get('error', '')}"
        return RunState(rid, "failed", n, next_attempt, str(failed.get("kind", "exception")), _one_line(err))
    if (run_dir / FAILED).exists():
        return RunState(rid, "failed", n, next_attempt, "exception", "FAILED.json is unreadable")
    if n:
        return RunState(
            rid,
            "interrupted",
            n,
            next_attempt,
            "interrupted",
            f"attempt {counted[-1]} left neither DONE.json nor FAILED.json (the sweep or its worker stopped mid-run)",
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


# --------------------------------------------------------------------------------------------------------------
# the worker side


def _log_tail(path: Path, lines: int = 20) -> list[str]:
    try:
        return path.read_text(encoding="utf-8", errors="replace").splitlines()[-lines:]
    except OSError:
        return []


def _limit_threads() -> None:
    """One intra-op thread per worker (runs get their parallelism from Ray, not from BLAS/torch threads)."""
    os.environ["OMP_NUM_THREADS"] = "1"
    os.environ["MKL_NUM_THREADS"] = "1"
    try:
        import torch
    except ImportError:
        return
    torch.set_num_threads(1)


def _json_safe(value: Any) -> Any:
    return json.loads(json.dumps(value, default=str))


def _promote(work_dir: Path, run_dir: Path) -> list[str]:
    """Move the run function's outputs from ``work/`` up into the run folder; returns their names."""
    names = sorted(p.name for p in work_dir.iterdir())
    bad = [n for n in names if n in RESERVED or n == WORK or n.startswith(ATTEMPT_PREFIX)]
    if bad:
        raise ValueError(f"the run function wrote {', '.join(bad)}, names the sweep engine reserves for itself")
    for name in names:
        target = run_dir / name
        if target.is_dir() and not target.is_symlink():
            shutil.rmtree(target)  # left by an earlier attempt that died while being promoted
        elif target.exists() or target.is_symlink():
            target.unlink()
        os.replace(work_dir / name, target)
    work_dir.rmdir()
    return names


def _prepare_work(run_dir: Path, attempt: int, resumable: bool) -> bool:
    """Make ``work/`` ready for an attempt; returns whether it holds an earlier attempt's output to resume from.

    For a run function that cannot resume, what an earlier attempt left in ``work/`` moves to that attempt's
    folder as ``partial/`` (kept, out of the way); a resumable one finds it in place.
    """
    wdir = run_dir / WORK
    leftover = wdir.is_dir() and any(wdir.iterdir())
    if leftover and not resumable:
        earlier = [p for k, p in _attempt_dirs(run_dir) if k < attempt] or [run_dir / f"{ATTEMPT_PREFIX}{attempt}"]
        target = earlier[-1] / "partial"
        n = 1
        while target.exists():
            n += 1
            target = earlier[-1] / f"partial-{n}"
        os.replace(wdir, target)
        leftover = False
    wdir.mkdir(exist_ok=True)
    return leftover


def execute_run(run_fn: RunFn, spec: Mapping[str, Any], run_dir: str | Path, attempt: int) -> dict[str, Any]:
    """Run one attempt of a run in this process (the body of the Ray task) and record its outcome.

    Writes ``attempt-<attempt>/STARTED.json``, runs ``run_fn(params, run_dir/work)`` with stdout/stderr sent to
    ``attempt-<attempt>/log.txt``, then moves the outputs up from ``work/`` and writes ``DONE.json`` last; if the
    function raises, writes ``FAILED.json`` (kind ``"exception"``, with the traceback) instead and leaves ``work/``
    for the next attempt. Returns the outcome record. A worker that dies leaves neither: the driver records that.
    """
    _limit_threads()
    rdir = Path(run_dir)
    if not rdir.is_dir():
        raise FileNotFoundError(
            f"run folder {rdir} is not visible on host {socket.gethostname()}: a sweep on a Ray cluster needs its"
            " output folder on a filesystem shared by the driver and every node"
        )
    adir = rdir / f"{ATTEMPT_PREFIX}{attempt}"
    adir.mkdir(exist_ok=True)
    rid = str(spec["run_id"])
    resumed = _prepare_work(rdir, attempt, bool(getattr(run_fn, "resumable", False)))
    started = {
        "run_id": rid,
        "attempt": attempt,
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "time": _now(),
        "resumes_work": resumed,
    }
    _write_json(adir / STARTED, started)
    t0 = time.monotonic()
    try:
        with (
            open(adir / LOG, "a", encoding="utf-8") as log,
            contextlib.redirect_stdout(log),
            contextlib.redirect_stderr(log),
        ):
            summary = run_fn(dict(spec["params"]), rdir / WORK)
        if summary is None:
            summary = {}
        if not isinstance(summary, Mapping):
            raise TypeError(f"the run function returned {type(summary).__name__}, not a mapping (its summary)")
        summary = _json_safe(dict(summary))
        files = _promote(rdir / WORK, rdir)
        duration = time.monotonic() - t0
        done = {**started, "finished": _now(), "duration_s": round(duration, 3), "files": files, "summary": summary}
        _write_json(rdir / DONE, done)
        return {"run_id": rid, "status": "done", "attempt": attempt, "duration_s": duration}
    except (Exception, SystemExit) as err:
        failed = {
            **started,
            "finished": _now(),
            "kind": "exception",
            "error_type": type(err).__name__,
            "error": str(err),
            "traceback": traceback.format_exc(),
            "log_tail": _log_tail(adir / LOG),
        }
        _write_json(adir / FAILED, failed)
        _write_json(rdir / FAILED, failed)
        return {"run_id": rid, "status": "failed", "attempt": attempt, "error": f"{type(err).__name__}: {err}"}


def resolve_run_fn(run_fn: RunFn | str | None) -> RunFn:
    """A run function from a callable, a ``"module:function"`` path, or None (:data:`deep.sweep.runfns.train_run`)."""
    if run_fn is None:
        from deep.sweep.runfns import train_run

        return train_run
    if callable(run_fn):
        return run_fn
    if not isinstance(run_fn, str) or run_fn.count(":") != 1:
        raise ValueError(f"run function must be 'module:function', got {run_fn!r}")
    module_name, attr = run_fn.split(":")
    try:
        obj = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as err:
        raise ValueError(f"run function {run_fn!r} cannot be imported: {err}") from err
    if not callable(obj):
        raise ValueError(f"run function {run_fn!r} is not callable")
    fn: RunFn = obj
    return fn


# --------------------------------------------------------------------------------------------------------------
# Ray


def ray_temp_dir(sweep_dir: Path) -> Path:
    """Where a local Ray keeps its files: ``sweep_dir/ray_tmp``, or ``/tmp/ray-<hash>`` when that is too long.

    See "Local Ray and its socket paths" in the module docstring for the limit.
    """
    sweep_dir = Path(sweep_dir).resolve()
    preferred = sweep_dir / "ray_tmp"
    limit = (103 if sys.platform == "darwin" else 107) - RAY_SOCKET_SUFFIX
    if len(str(preferred).encode()) <= limit:
        return preferred
    digest = hashlib.sha1(str(sweep_dir).encode()).hexdigest()[:12]
    return Path("/tmp") / f"ray-{digest}"


def _project_root() -> Path:
    return Path(__file__).resolve().parents[2]


@contextlib.contextmanager
def _ray_session(sweep_dir: Path, address: str | None, num_cpus: int | None) -> Iterator[Any]:
    import ray

    if ray.is_initialized():
        yield ray
        return
    if address is None:
        os.environ["RAY_AUTH_MODE"] = "disabled"
        # Workers inherit the raylet's environment: make the project importable in them without an install.
        root = str(_project_root())
        path = os.environ.get("PYTHONPATH", "")
        if root not in path.split(os.pathsep):
            os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (root, path) if p)
        tmp = ray_temp_dir(sweep_dir)
        tmp.mkdir(parents=True, exist_ok=True)
        link = sweep_dir / "ray_tmp"
        if tmp != link and not link.exists() and not link.is_symlink():
            link.symlink_to(tmp, target_is_directory=True)
        ray.init(
            num_cpus=num_cpus or os.cpu_count() or 1,
            include_dashboard=False,
            _temp_dir=str(tmp),
            log_to_driver=False,
            logging_level=logging.WARNING,
        )
    else:
        ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
    try:
        yield ray
    finally:
        ray.shutdown()


def _ray_failure_kind(err: BaseException) -> str:
    import ray.exceptions as rex

    if isinstance(err, rex.TaskCancelledError):
        return "interrupted"
    if isinstance(err, rex.RayTaskError):
        return "exception"
    return "worker_died"


# --------------------------------------------------------------------------------------------------------------
# the driver


@contextlib.contextmanager
def _sweep_lock(sweep_dir: Path) -> Iterator[None]:
    fh = open(sweep_dir / ".lock", "w")  # noqa: SIM115 - held for the whole sweep
    try:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as err:
            raise ValueError(f"{sweep_dir}: another sweep is running on this folder") from err
        yield
    finally:
        fh.close()


def _check_folder(sweep_dir: Path, config: SweepConfig, resume: bool) -> None:
    """Refuse a folder holding runs without ``resume``, and a run recorded with other parameters."""
    runs_dir = sweep_dir / "runs"
    existing = sorted(p.name for p in runs_dir.iterdir()) if runs_dir.is_dir() else []
    if existing and not resume:
        raise ValueError(
            f"{sweep_dir} already holds a sweep ({len(existing)} run folders): pass --resume to continue it, or"
            " choose another --out"
        )
    for spec in config.runs:
        recorded = _read_json(runs_dir / spec.run_id / PARAMS)
        if recorded is None:
            continue
        new = _json_safe(dict(spec.params))
        old = recorded.get("params", {})
        if old != new:
            keys = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
            raise ValueError(
                f"run {spec.run_id} in {sweep_dir} was made with other parameters ({', '.join(keys)} differ):"
                " resume it with the config it was started with, or choose another --out"
            )


def _record_failure(run_dir: Path, attempt: int, kind: str, err: BaseException) -> None:
    """The driver's record of an attempt that ended without its own (the worker died, or Ray failed it)."""
    adir = run_dir / f"{ATTEMPT_PREFIX}{attempt}"
    started = _read_json(adir / STARTED) or {}
    failed = {
        "run_id": run_dir.name,
        "attempt": attempt,
        "host": started.get("host"),
        "pid": started.get("pid"),
        "time": started.get("time"),
        "finished": _now(),
        "kind": kind,
        "error_type": type(err).__name__,
        "error": _one_line(str(err), 2000),
        "traceback": str(err),
        "started": bool(started),
        "log_tail": _log_tail(adir / LOG),
    }
    adir.mkdir(parents=True, exist_ok=True)
    _write_json(adir / FAILED, failed)
    _write_json(run_dir / FAILED, failed)


def _prepare_attempt(run_dir: Path, spec: RunSpec) -> int:
    """Write params.json (first time), clear the latest failure (its copy stays in its attempt folder), and
    return the number of the attempt to start (an earlier attempt folder that never started is reused)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    if not (run_dir / PARAMS).exists():
        _write_json(run_dir / PARAMS, {**spec.to_json(), "created": _now()})
    (run_dir / FAILED).unlink(missing_ok=True)
    attempt = run_state(run_dir).next_attempt
    adir = run_dir / f"{ATTEMPT_PREFIX}{attempt}"
    if adir.exists():
        shutil.rmtree(adir)
    adir.mkdir()
    return attempt


def _write_sweep_record(sweep_dir: Path, config: SweepConfig) -> None:
    source_text = None
    if config.source and Path(config.source).is_file():
        source_text = Path(config.source).read_text(encoding="utf-8")
    record = {
        "name": config.name,
        "description": config.description,
        "source": config.source,
        "source_text": source_text,
        "fingerprint": config.fingerprint(),
        "updated": _now(),
        "runs": [r.to_json() for r in config.runs],
    }
    _write_json(sweep_dir / "sweep.json", record)


def _write_summary(sweep_dir: Path, config: SweepConfig, cap: int) -> list[RunState]:
    states = sweep_states(sweep_dir, config)
    counts: dict[str, int] = {}
    for s in states:
        counts[s.status] = counts.get(s.status, 0) + 1
    _write_json(
        sweep_dir / "summary.json",
        {
            "name": config.name,
            "time": _now(),
            "max_attempts": cap,
            "counts": counts,
            "runs": [dataclasses.asdict(s) for s in states],
        },
    )
    return states


def _todo(sweep_dir: Path, config: SweepConfig, cap: int) -> list[RunSpec]:
    """The runs to attempt: not done, and under the cap of attempts."""
    states = {s.run_id: s for s in sweep_states(sweep_dir, config)}
    return [r for r in config.runs if states[r.run_id].status != "done" and states[r.run_id].attempts < cap]


def _check_runs(fn: RunFn, runs: Sequence[RunSpec]) -> None:
    """The run function's ``check`` on each run; ValueError naming the run."""
    check = getattr(fn, "check", None)
    if callable(check):
        for spec in runs:
            try:
                check(dict(spec.params))
            except ValueError as err:
                raise ValueError(f"run {spec.run_id}: {err}") from err


def run_sweep(
    config: SweepConfig,
    out: str | Path,
    *,
    run_fn: RunFn | str | None = None,
    address: str | None = None,
    max_retries: int | None = None,
    resume: bool = False,
    num_cpus: int | None = None,
    progress: bool = True,
    poll_s: float = 0.5,
    log: Callable[[str], None] = print,
) -> SweepResult:
    """Run every run of ``config`` not yet done in ``out`` as a Ray task; see the module docstring.

    Parameters
    ----------
    config : the expanded sweep.
    out : the sweep folder (created).
    run_fn : the run function, a ``"module:function"`` path, or None for ``config.run_fn`` or else
        :data:`deep.sweep.runfns.train_run`.
    address : a Ray cluster (``"auto"``, ``"ray://host:port"``); None starts a local Ray with ``num_cpus``
        (default: the machine's cores).
    max_retries : retries per run after its first attempt (default ``config.max_retries``); at most
        ``1 + max_retries`` attempts in all, counted in the run folder over every invocation.
    resume : continue a sweep folder that already has runs (without it such a folder is refused).
    progress : show a tqdm bar of runs done/running/failed.
    """
    retries = config.max_retries if max_retries is None else max_retries
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        raise ValueError(f"max_retries must be an integer ≥ 0, got {retries!r}")
    cap = 1 + retries
    fn = resolve_run_fn(run_fn if run_fn is not None else config.run_fn)
    sweep_dir = Path(out).resolve()
    _check_folder(sweep_dir, config, resume)
    _check_runs(fn, _todo(sweep_dir, config, cap))  # before anything is written
    sweep_dir.mkdir(parents=True, exist_ok=True)
    with _sweep_lock(sweep_dir):
        _check_folder(sweep_dir, config, resume)  # again, now that no other sweep can change the folder
        before = {s.run_id: s for s in sweep_states(sweep_dir, config)}
        skipped = tuple(rid for rid, s in before.items() if s.status == "done")
        todo = _todo(sweep_dir, config, cap)
        gave_up_before = [s for s in before.values() if s.status != "done" and s.attempts >= cap]
        _write_sweep_record(sweep_dir, config)
        retrying = [before[r.run_id] for r in todo if before[r.run_id].status in ("failed", "interrupted")]
        if retrying:
            log(f"retrying {len(retrying)} run(s) that did not finish before:")
            for s in retrying:
                log("  " + s.describe(cap))
        if gave_up_before:
            log(f"{len(gave_up_before)} run(s) reached the retry cap ({cap} attempts) and are not retried:")
            for s in gave_up_before:
                log("  " + s.describe(cap))
        ran: list[str] = []
        interrupted = False
        if todo:
            interrupted = _drive(config, sweep_dir, todo, fn, cap, address, num_cpus, progress, poll_s, ran)
        states = _write_summary(sweep_dir, config, cap)
    not_done = tuple(s for s in states if s.status != "done")
    return SweepResult(
        sweep_dir=sweep_dir,
        total=len(config.runs),
        done=tuple(s.run_id for s in states if s.status == "done"),
        skipped=skipped,
        ran=tuple(ran),
        failed=not_done,
        gave_up=tuple(s.run_id for s in not_done if s.attempts >= cap),
        max_attempts=cap,
        interrupted=interrupted,
    )


def _drive(
    config: SweepConfig,
    sweep_dir: Path,
    todo: Sequence[RunSpec],
    fn: RunFn,
    cap: int,
    address: str | None,
    num_cpus: int | None,
    progress: bool,
    poll_s: float,
    ran: list[str],
) -> bool:
    """Submit ``todo`` and wait for it; returns whether it was interrupted (Ctrl-C)."""
    from tqdm import tqdm

    runs_dir = sweep_dir / "runs"
    with _ray_session(sweep_dir, address, num_cpus) as ray:
        remote = ray.remote(execute_run)
        fn_ref = ray.put(fn)
        pending: dict[Any, tuple[RunSpec, int]] = {}

        def submit(spec: RunSpec) -> None:
            attempt = _prepare_attempt(runs_dir / spec.run_id, spec)
            ref = remote.options(
                **spec.resources.ray_options(), max_retries=0, retry_exceptions=False, name=f"run {spec.run_id}"
            ).remote(fn_ref, spec.to_json(), str(runs_dir / spec.run_id), attempt)
            pending[ref] = (spec, attempt)
            if spec.run_id not in ran:
                ran.append(spec.run_id)

        done = failed = finished = 0
        bar = tqdm(total=len(todo), desc=f"sweep {config.name}", unit="run", disable=not progress, dynamic_ncols=True)
        try:
            for spec in todo:
                submit(spec)
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1, timeout=poll_s)
                for ref in ready:
                    spec, attempt = pending.pop(ref)
                    run_dir = runs_dir / spec.run_id
                    try:
                        outcome = ray.get(ref)
                    except Exception as err:  # a Ray error: the worker died, or execute_run itself raised
                        kind = _ray_failure_kind(err)
                        _record_failure(run_dir, attempt, kind, err)
                        if kind == "worker_died" and run_state(run_dir).attempts < cap:
                            submit(spec)
                            continue
                        failed += 1
                    else:
                        if outcome.get("status") == "done":
                            done += 1
                        else:
                            failed += 1
                    finished += 1
                running = sum(
                    1 for s, k in pending.values() if (runs_dir / s.run_id / f"{ATTEMPT_PREFIX}{k}" / STARTED).exists()
                )
                bar.set_postfix(done=done, running=running, failed=failed, refresh=False)
                bar.update(finished)
                finished = 0
                bar.refresh()
        except KeyboardInterrupt:
            for ref in pending:
                ray.cancel(ref, force=True)
            return True
        finally:
            bar.close()
    return False
