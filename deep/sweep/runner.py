"""Run a sweep: one Ray task per training run, each writing its results atomically into its own folder.

Layout of a sweep folder ``OUT`` (everything the engine writes; nothing goes to ``~/ray_results``: it uses Ray
core tasks only, no Tune or Train)::

    OUT/sweep.json                 the expanded config (name, source text, every run's id and parameters)
    OUT/summary.json               the state of every run after the last invocation (the run folders are the truth)
    OUT/ray_tmp/                   a local Ray's files, in ray/ (or a symlink to /tmp/ray-<hash>, see
                                   :mod:`deep.sweep.cluster`)
    OUT/runs/<run_id>/params.json  the run's record (id, parameters, resources), written before its first attempt
    OUT/runs/<run_id>/attempt-<k>/ the k-th attempt: STARTED.json (host, pid, Ray node, time), log.txt (the run's
                                   stdout and stderr), FAILED.json if it failed, partial/ (what it left, see below)
    OUT/runs/<run_id>/work/        the run function's folder while the run is not done
    OUT/runs/<run_id>/...          the run function's outputs, moved up from work/ when it returned
    OUT/runs/<run_id>/DONE.json    written last (atomically): attempt, host, Ray node, timings, the run's summary
    OUT/runs/<run_id>/FAILED.json  the latest failure (kind, error, traceback, log tail)

A run is *done* when ``DONE.json`` exists, *failed* when ``FAILED.json`` exists, *interrupted* when an attempt
started but left neither (the sweep or its worker stopped mid-run), and *pending* otherwise
(:mod:`deep.sweep.state`). Its outputs appear in its folder only once it succeeded (:mod:`deep.sweep.worker`).
The attempts of a run are its ``attempt-<k>`` folders that started (``STARTED.json``) or recorded a failure; a
run gets at most ``1 + max_retries`` of them over all invocations. Within one invocation a run whose worker died
(a crash, OOM kill, a lost node) is retried at once while under the cap, on any node with room; a run whose
function raised is not (the error is usually deterministic): ``--resume`` retries it, after skipping every done
run.

The run function (:mod:`deep.sweep.runfns`) is ``run_fn(params, run_dir) -> summary``; one with ``resumable =
True`` finds in ``work/`` what a dead attempt left (its checkpoint), otherwise that moves to the attempt's
``partial/``. Ray itself (a local Ray, or a cluster by address, and their authentication) is
:mod:`deep.sweep.cluster`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import shutil
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from are_ref.cli_args import progress_bar
from deep.sweep.cluster import RAY_SOCKET_SUFFIX, failure_kind, ray_session, ray_temp_dir
from deep.sweep.config import RunSpec, SweepConfig
from deep.sweep.runfns import RunFn, resolve_run_fn
from deep.sweep.state import (
    ATTEMPT_PREFIX,
    DONE,
    FAILED,
    LOG,
    PARAMS,
    STARTED,
    WORK,
    RunState,
    json_safe,
    log_tail,
    now,
    one_line,
    read_json,
    run_state,
    sweep_states,
    write_json,
)
from deep.sweep.worker import execute_run

__all__ = [
    "DONE",
    "FAILED",
    "PARAMS",
    "RAY_SOCKET_SUFFIX",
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
    "sweep_running",
    "sweep_states",
]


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


def sweep_running(sweep_dir: Path) -> bool:
    """Whether a sweep driver holds the lock of ``sweep_dir`` now (its runs in flight are running, not
    interrupted)."""
    lock = Path(sweep_dir) / ".lock"
    if not lock.exists():
        return False
    with open(lock) as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
    return False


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
        recorded = read_json(runs_dir / spec.run_id / PARAMS)
        if recorded is None:
            continue
        new = json_safe(dict(spec.params))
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
    started = read_json(adir / STARTED) or {}
    failed = {
        "run_id": run_dir.name,
        "attempt": attempt,
        "host": started.get("host"),
        "pid": started.get("pid"),
        "node_id": started.get("node_id"),
        "time": started.get("time"),
        "finished": now(),
        "kind": kind,
        "error_type": type(err).__name__,
        "error": one_line(str(err), 2000),
        "traceback": str(err),
        "started": bool(started),
        "log_tail": log_tail(adir / LOG),
    }
    adir.mkdir(parents=True, exist_ok=True)
    write_json(adir / FAILED, failed)
    write_json(run_dir / FAILED, failed)


def _prepare_attempt(run_dir: Path, spec: RunSpec) -> int:
    """Write params.json (first time), clear the latest failure (its copy stays in its attempt folder), and
    return the number of the attempt to start (an earlier attempt folder that never started is reused)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    if not (run_dir / PARAMS).exists():
        write_json(run_dir / PARAMS, {**spec.to_json(), "created": now()})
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
        "updated": now(),
        "runs": [r.to_json() for r in config.runs],
    }
    write_json(sweep_dir / "sweep.json", record)


def _write_summary(sweep_dir: Path, config: SweepConfig, cap: int) -> list[RunState]:
    states = sweep_states(sweep_dir, config)
    counts: dict[str, int] = {}
    for s in states:
        counts[s.status] = counts.get(s.status, 0) + 1
    write_json(
        sweep_dir / "summary.json",
        {
            "name": config.name,
            "time": now(),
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
    progress : show a tqdm bar of runs done/running/failed (when stderr is a terminal).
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
    runs_dir = sweep_dir / "runs"
    with ray_session(sweep_dir, address, num_cpus) as session:
        ray = session.ray
        remote = ray.remote(execute_run)
        fn_ref = ray.put(fn)
        pending: dict[Any, tuple[RunSpec, int]] = {}

        def submit(spec: RunSpec) -> None:
            attempt = _prepare_attempt(runs_dir / spec.run_id, spec)
            # SPREAD: runs are long and independent; on a cluster they go to the least loaded nodes rather than
            # filling the driver's node first (Ray's default packs a node to half its CPUs before spilling)
            ref = remote.options(
                **spec.resources.ray_options(),
                max_retries=0,
                retry_exceptions=False,
                name=f"run {spec.run_id}",
                scheduling_strategy="SPREAD",
            ).remote(fn_ref, spec.to_json(), str(runs_dir / spec.run_id), attempt)
            pending[ref] = (spec, attempt)
            if spec.run_id not in ran:
                ran.append(spec.run_id)

        done = failed = finished = 0
        # drawn only when stderr is a terminal (a log file or a pipe gets none), and never with progress=False
        bar = progress_bar(total=len(todo), enabled=None if progress else False, desc=f"sweep {config.name}",
                           unit="run", dynamic_ncols=True)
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
                        kind = failure_kind(err)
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
