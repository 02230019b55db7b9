"""The worker side of a sweep: one attempt of one run, in the process Ray gives it, recorded in the run folder.

:func:`execute_run` is the body of the Ray task. It writes ``attempt-<k>/STARTED.json`` (host, pid, time and the
Ray node the attempt runs on), runs the run function with stdout/stderr in ``attempt-<k>/log.txt``, then moves the
outputs up from ``work/`` and writes ``DONE.json`` last, or ``FAILED.json`` when the function raised. A worker
that dies leaves neither: the driver (:mod:`deep.sweep.runner`) records that. The run folder must be visible
here: on a cluster, a filesystem shared by the driver and every node.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import sys
import time
import traceback
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from deep.sweep.runfns import RunFn
from deep.sweep.state import (
    ATTEMPT_PREFIX,
    DONE,
    FAILED,
    LOG,
    RESERVED,
    STARTED,
    WORK,
    attempt_dirs,
    json_safe,
    log_tail,
    now,
    write_json,
)

__all__ = ["RunFolderError", "execute_run", "node_identity"]


class RunFolderError(OSError):
    """The run folder cannot be seen or written where the attempt runs (a node without the shared filesystem)."""


def node_identity() -> dict[str, Any]:
    """The Ray node this process runs on (``node_id``, Ray's hex id), None outside a Ray worker."""
    ray = sys.modules.get("ray")
    if ray is None or not ray.is_initialized():
        return {"node_id": None}
    return {"node_id": ray.get_runtime_context().get_node_id()}


def _limit_threads() -> None:
    """One intra-op thread per worker (runs get their parallelism from Ray, not from BLAS/torch threads)."""
    os.environ["OMP_NUM_THREADS"] = "1"
    os.environ["MKL_NUM_THREADS"] = "1"
    try:
        import torch
    except ImportError:
        return
    torch.set_num_threads(1)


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
        earlier = [p for k, p in attempt_dirs(run_dir) if k < attempt] or [run_dir / f"{ATTEMPT_PREFIX}{attempt}"]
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
    A worker told to exit (SystemExit: Ray ends the tasks of a driver that died) records the attempt as
    ``"interrupted"`` and exits.
    """
    _limit_threads()
    rdir = Path(run_dir)
    adir = rdir / f"{ATTEMPT_PREFIX}{attempt}"
    try:
        if not rdir.is_dir():
            raise FileNotFoundError(f"no such folder: {rdir}")
        adir.mkdir(exist_ok=True)
    except OSError as err:
        raise RunFolderError(
            f"run folder {rdir} cannot be written on host {socket.gethostname()} (Ray node"
            f" {node_identity()['node_id']}): {err}. A sweep on a Ray cluster needs its sweep folder (--out) on a"
            " filesystem that every node shares, at the same path as on the driver, writable by the user Ray runs"
            " as there (see docs/sweeps.md, 'From one machine to a cluster')"
        ) from err
    rid = str(spec["run_id"])
    resumed = _prepare_work(rdir, attempt, bool(getattr(run_fn, "resumable", False)))
    started = {
        "run_id": rid,
        "attempt": attempt,
        "host": socket.gethostname(),
        "pid": os.getpid(),
        **node_identity(),
        "time": now(),
        "resumes_work": resumed,
    }
    write_json(adir / STARTED, started)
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
        summary = json_safe(dict(summary))
        files = _promote(rdir / WORK, rdir)
        duration = time.monotonic() - t0
        done = {**started, "finished": now(), "duration_s": round(duration, 3), "files": files, "summary": summary}
        write_json(rdir / DONE, done)
        return {"run_id": rid, "status": "done", "attempt": attempt, "duration_s": duration}
    except (Exception, SystemExit) as err:
        # SystemExit: the process was told to exit mid-run (Ray ends the workers of a driver that died, or a
        # shutdown): the attempt is interrupted, not failed by the run function, and the process exits as told
        stopped = isinstance(err, SystemExit)
        failed = {
            **started,
            "finished": now(),
            "kind": "interrupted" if stopped else "exception",
            "error_type": type(err).__name__,
            "error": f"the worker process was told to exit (code {err})" if stopped else str(err),
            "traceback": traceback.format_exc(),
            "log_tail": log_tail(adir / LOG),
        }
        write_json(adir / FAILED, failed)
        write_json(rdir / FAILED, failed)
        if stopped:
            raise
        return {"run_id": rid, "status": "failed", "attempt": attempt, "error": f"{type(err).__name__}: {err}"}
