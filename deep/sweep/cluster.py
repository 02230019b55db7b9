"""Ray for a sweep: a local Ray the engine starts itself, or a cluster it connects to; their files and their
authentication.

A local Ray (no address)
------------------------
The engine starts it with the machine's cores (or ``num_cpus``), no dashboard, and its session files in
``OUT/ray_tmp``. Ray puts Unix sockets at ``<temp>/session_<date>_<usec>_<pid>/sockets/plasma_store`` and a socket
path may not exceed 107 bytes (103 on macOS); the session part takes up to 67, so when ``OUT/ray_tmp`` is longer
than 40 bytes (36 on macOS) the engine uses ``/tmp/ray-<sha1(OUT)[:12]>`` instead and leaves a symlink
``OUT/ray_tmp`` pointing to it (:func:`ray_temp_dir`). Ray makes the root of its temp folder world-writable
(0777, so that several users can share ``/tmp/ray``); the engine gives Ray ``OUT/ray_tmp/ray`` and keeps
``OUT/ray_tmp`` itself 0700, so nobody else can reach the sockets of a sweep's Ray.

Authentication. Ray (2.52 and later) reads ``RAY_AUTH_MODE`` when it is imported, and from 2.59 on a local Ray uses
token authentication unless it is ``disabled``. The client and the cluster processes must agree: the engine never
changes the mode (setting it after ``import ray`` is what broke the sweep on Ray 2.61: a client in token mode and a
cluster without tokens), and in token mode it makes sure a token exists before the cluster starts: the user's own
(``RAY_AUTH_TOKEN``, ``RAY_AUTH_TOKEN_PATH`` or ``~/.ray/auth_token``, Ray's order), else a fresh random one put
in ``RAY_AUTH_TOKEN`` of this process, which the cluster processes inherit (nothing is written to ``~/.ray``).
:func:`local_ray_env` says what it sets.

A cluster (``address``)
-----------------------
``address`` is what ``ray.init`` takes: ``HOST:PORT`` of the head node's GCS (``ray start --head --port PORT``),
``auto`` (the cluster ``ray start`` started on this machine) or ``ray://HOST:PORT`` (Ray Client). The engine
changes nothing of the environment: the cluster keeps its own authentication, and a client that has no token (or
the wrong one) for a cluster started with ``RAY_AUTH_MODE=token`` gets a :class:`ClusterConnectionError` naming
what is missing (the token, given the way Ray documents it: ``RAY_AUTH_TOKEN``, ``RAY_AUTH_TOKEN_PATH`` or
``~/.ray/auth_token``, with ``RAY_AUTH_MODE=token``). The nodes need the project installed in the same
environment, and the sweep folder on a filesystem every node shares at the same path (see docs/sweeps.md).
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import secrets
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = [
    "RAY_SOCKET_SUFFIX",
    "ClusterConnectionError",
    "RaySession",
    "failure_kind",
    "local_ray_env",
    "ray_session",
    "ray_temp_dir",
    "start_local_ray",
]

#: Bytes of a Ray socket path after the temp dir: "/ray" (the engine's subfolder, see the module docstring) +
#: "/session_" + date (19) + "_" + usec (6) + "_" + pid (≤ 7) + "/sockets/" + "plasma_store" + ".NN" (Ray's
#: counter when the name is taken).
RAY_SOCKET_SUFFIX = 71
#: The environment variables of Ray's token authentication, and its default token file.
AUTH_MODE = "RAY_AUTH_MODE"
AUTH_TOKEN = "RAY_AUTH_TOKEN"
AUTH_TOKEN_PATH = "RAY_AUTH_TOKEN_PATH"
DEFAULT_TOKEN_FILE = Path("~/.ray/auth_token")


class ClusterConnectionError(ValueError):
    """The sweep cannot connect to the Ray cluster at the address given (the message says why and what to do)."""


@dataclass(frozen=True)
class RaySession:
    """The Ray a sweep runs on: the ``ray`` module, the address connected to (None: a local Ray), whether this
    process started it, and the local Ray's temp folder."""

    ray: Any
    address: str | None
    started_here: bool
    temp_dir: Path | None = None


def ray_temp_dir(sweep_dir: Path) -> Path:
    """The folder ``OUT/ray_tmp`` that holds a local Ray's files (``<it>/ray``), or ``/tmp/ray-<hash>`` when that
    is too long for Ray's socket paths (see the module docstring)."""
    sweep_dir = Path(sweep_dir).resolve()
    preferred = sweep_dir / "ray_tmp"
    limit = (103 if sys.platform == "darwin" else 107) - RAY_SOCKET_SUFFIX
    if len(str(preferred).encode()) <= limit:
        return preferred
    digest = hashlib.sha1(str(sweep_dir).encode()).hexdigest()[:12]
    return Path("/tmp") / f"ray-{digest}"


def project_root() -> Path:
    """The checkout this package runs from (put on a local Ray's workers' ``PYTHONPATH``)."""
    return Path(__file__).resolve().parents[2]


def _has_token() -> bool:
    """Whether Ray will find a token in this process: ``RAY_AUTH_TOKEN``, ``RAY_AUTH_TOKEN_PATH``, or the default
    file (Ray's order)."""
    if os.environ.get(AUTH_TOKEN, "").strip():
        return True
    if os.environ.get(AUTH_TOKEN_PATH):
        return True  # Ray reads it (and refuses an empty or unreadable file itself, naming it)
    default = DEFAULT_TOKEN_FILE.expanduser()
    return default.is_file() and bool(default.read_text(encoding="utf-8", errors="replace").strip())


def local_ray_env() -> dict[str, str]:
    """Set, in this process's environment, what a local Ray started from here needs, and return what was set.

    - ``PYTHONPATH`` gains the project root (workers inherit the raylet's environment: an uninstalled checkout
      works);
    - unless ``RAY_AUTH_MODE`` is ``disabled``, and no token is provided, ``RAY_AUTH_TOKEN`` gets a fresh random
      token (64 hex digits), so that the client and the cluster it starts agree (see the module docstring). The
      mode itself is never changed.
    """
    added: dict[str, str] = {}
    root = str(project_root())
    path = os.environ.get("PYTHONPATH", "")
    if root not in path.split(os.pathsep):
        added["PYTHONPATH"] = os.pathsep.join(p for p in (root, path) if p)
    if os.environ.get(AUTH_MODE, "").strip().lower() != "disabled" and not _has_token():
        added[AUTH_TOKEN] = secrets.token_hex(32)
    os.environ.update(added)
    return added


def _private_folder(folder: Path) -> None:
    """``folder`` created if needed, and mode 0700 when this user owns it."""
    folder.mkdir(parents=True, exist_ok=True)
    with contextlib.suppress(OSError):
        if folder.stat().st_uid == os.getuid():
            folder.chmod(0o700)


def start_local_ray(temp_root: Path, num_cpus: int | None = None, **init_kwargs: Any) -> Any:
    """``ray.init`` of a local Ray with its files in ``temp_root/ray`` (``temp_root`` kept 0700); returns ``ray``.

    Sets :func:`local_ray_env` first. ``init_kwargs`` go to ``ray.init`` (defaults: no dashboard, no log
    forwarding to the driver, warnings only).
    """
    local_ray_env()
    import ray

    _private_folder(temp_root)
    kwargs: dict[str, Any] = {
        "include_dashboard": False,
        "log_to_driver": False,
        "logging_level": logging.WARNING,
        **init_kwargs,
    }
    ray.init(num_cpus=num_cpus or os.cpu_count() or 1, _temp_dir=str(temp_root / "ray"), **kwargs)
    return ray


def _auth_hint(err: BaseException) -> str | None:
    """The missing piece, when ``err`` is Ray's refusal for want of a (valid) token; None for other errors."""
    text = f"{type(err).__name__}: {err}"
    lowered = text.lower()
    if not any(k in lowered for k in ("authenticat", "auth token", "unauthenticated", "unauthorized", "token")):
        return None
    have = []
    if os.environ.get(AUTH_TOKEN, "").strip():
        have.append(f"{AUTH_TOKEN} is set")
    if os.environ.get(AUTH_TOKEN_PATH):
        have.append(f"{AUTH_TOKEN_PATH}={os.environ[AUTH_TOKEN_PATH]}")
    if DEFAULT_TOKEN_FILE.expanduser().is_file():
        have.append(f"{DEFAULT_TOKEN_FILE} exists")
    mode = os.environ.get(AUTH_MODE)
    state = (
        f"this client has {', '.join(have)} (the token may be wrong)" if have else "this client has no token"
    ) + (f", {AUTH_MODE}={mode}" if mode else f", {AUTH_MODE} unset")
    return (
        f"the cluster requires token authentication and {state}. Provide the cluster's token as Ray documents it:"
        f" {AUTH_TOKEN}=<token> (or {AUTH_TOKEN_PATH}=<file>, or the file {DEFAULT_TOKEN_FILE}) with"
        f" {AUTH_MODE}=token, in the environment of are-ref sweep; `ray get-auth-token` on the head node prints it."
        f" Ray said: {' '.join(text.split())[:400]}"
    )


def connect(address: str) -> Any:
    """``ray.init(address=...)`` to an existing cluster, its authentication untouched; returns ``ray``.

    ClusterConnectionError naming what is missing when the cluster refuses this client's token (or that it has
    none), or when nothing answers at ``address``.
    """
    import ray

    try:
        ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
    except Exception as err:
        with contextlib.suppress(Exception):
            ray.shutdown()
        hint = _auth_hint(err)
        if hint is not None:
            raise ClusterConnectionError(f"cannot connect to the Ray cluster at {address}: {hint}") from err
        said = " ".join(str(err).split())[:400]
        raise ClusterConnectionError(
            f"cannot connect to the Ray cluster at {address} ({type(err).__name__}: {said});"
            " give the head node's address as HOST:PORT (the --port of `ray start --head`), 'auto', or"
            " ray://HOST:PORT"
        ) from err
    return ray


@contextlib.contextmanager
def ray_session(sweep_dir: Path, address: str | None, num_cpus: int | None) -> Iterator[RaySession]:
    """The Ray of a sweep for the duration of the block: a Ray already initialised in this process (reused and
    left running), else a connection to ``address``, else a local Ray in ``sweep_dir/ray_tmp`` (see the module
    docstring); shut down at the end when it was started or connected here."""
    import ray

    if ray.is_initialized():
        yield RaySession(ray, address, started_here=False)
        return
    if address is None:
        tmp = ray_temp_dir(sweep_dir)
        link = Path(sweep_dir) / "ray_tmp"
        _private_folder(tmp)
        if tmp != link and not link.exists() and not link.is_symlink():
            link.symlink_to(tmp, target_is_directory=True)
        start_local_ray(tmp, num_cpus)
        session = RaySession(ray, None, started_here=True, temp_dir=tmp / "ray")
    else:
        connect(address)
        session = RaySession(ray, address, started_here=False)
    try:
        yield session
    finally:
        ray.shutdown()


def failure_kind(err: BaseException) -> str:
    """The kind of a Ray error from ``ray.get`` of a run: ``"interrupted"`` (cancelled), ``"exception"`` (the
    task raised) or ``"worker_died"`` (its worker or node was lost)."""
    import ray.exceptions as rex

    if isinstance(err, rex.TaskCancelledError):
        return "interrupted"
    if isinstance(err, rex.RayTaskError):
        return "exception"
    return "worker_died"
