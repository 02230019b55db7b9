"""Sweep fixtures: a Ray cluster of separate ``ray start`` nodes on loopback, torn down by the PIDs it started.

:class:`LoopbackCluster` starts a head node and worker nodes as ``ray start --block`` processes, each in its own
process group and temp folder, bound to 127.0.0.1, on ports picked free at run time (tests run under
pytest-xdist, several clusters may run at once), and stops them by those process groups only: never ``ray stop``,
which would stop every Ray on the machine.
"""

from __future__ import annotations

import contextlib
import os
import random
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Ports each node may use for its workers (Ray needs one per worker process).
WORKER_PORTS = 24


#: Ports are drawn from here: below Linux's ephemeral range (32768-60999), so that no outgoing connection can
#: take one between the draw and Ray binding it.
PORT_RANGE = (20000, 32000)


def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


class _Ports:
    """Free ports drawn at random from :data:`PORT_RANGE`, each handed out once (a node's ports never overlap
    another's, even before Ray binds them)."""

    def __init__(self) -> None:
        self.taken: set[int] = set()
        self.rng = random.Random()

    def range(self, n: int) -> int:
        """The first of ``n`` consecutive free ports."""
        for _ in range(1000):
            base = self.rng.randrange(PORT_RANGE[0], PORT_RANGE[1] - n)
            block = range(base, base + n)
            if not self.taken.intersection(block) and all(_port_free(p) for p in block):
                self.taken.update(block)
                return base
        raise RuntimeError(f"no {n} consecutive free ports in {PORT_RANGE} on 127.0.0.1")

    def one(self) -> int:
        return self.range(1)


def _children(pid: int) -> list[int]:
    """Every descendant of ``pid`` (from /proc)."""
    parents: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        with contextlib.suppress(OSError, ValueError, IndexError):
            stat = (entry / "stat").read_text()
            ppid = int(stat[stat.rindex(")") + 2 :].split()[1])
            parents.setdefault(ppid, []).append(int(entry.name))
    out, todo = [], [pid]
    while todo:
        kids = parents.get(todo.pop(), [])
        out += kids
        todo += kids
    return out


def _has_ray_client() -> bool:
    from ray._private.utils import get_ray_client_dependency_error

    return get_ray_client_dependency_error() is None


def cmdline(pid: int) -> list[str]:
    """The command line of a process ([] when it is gone)."""
    try:
        return [a for a in Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0") if a]
    except OSError:
        return []


def alive(pid: int) -> bool:
    """Whether a process exists and is not a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"


@dataclass
class Node:
    """One ``ray start --block`` process (its own process group) and what it was given."""

    name: str
    proc: subprocess.Popen[bytes]
    temp_dir: Path
    node_manager_port: int
    log: Path

    def processes(self) -> list[int]:
        """The PIDs of this node: the ``ray start`` process and its descendants."""
        return [self.proc.pid, *_children(self.proc.pid)]

    def raylet_pid(self) -> int | None:
        """The PID of this node's raylet (found among its processes by the node manager port it was given)."""
        for pid in self.processes():
            args = cmdline(pid)
            if args and args[0].endswith("raylet") and f"--node_manager_port={self.node_manager_port}" in args:
                return pid
        return None

    def node_id(self) -> str | None:
        """Ray's id of this node (its raylet's ``--node_id``), once the raylet runs."""
        pid = self.raylet_pid()
        for arg in cmdline(pid) if pid else []:
            if arg.startswith("--node_id="):
                return arg.split("=", 1)[1]
        return None


@dataclass
class LoopbackCluster:
    """A Ray cluster of separate nodes on 127.0.0.1 (see the module docstring); ``env`` is the environment of its
    nodes and of drivers meant to connect to it (``RAY_AUTH_TOKEN`` when ``token`` is set)."""

    base: Path
    token: str | None = None
    nodes: list[Node] = field(default_factory=list)
    gcs_port: int = 0
    ports: _Ports = field(default_factory=_Ports)

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.gcs_port}"

    @property
    def env(self) -> dict[str, str]:
        env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
        env.update({"PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "RAY_USAGE_STATS_ENABLED": "0"})
        env["HOME"] = str(self.base / "home")  # no ~/.ray/auth_token of the machine's user can stand in
        if self.token is not None:
            env.update({"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": self.token})
        return env

    @property
    def driver_env(self) -> dict[str, str]:
        """The environment of a driver on this machine: :attr:`env`, and loopback as its own address (Ray replaces
        127.0.0.1 in an address by the machine's IP unless told that the driver is alone on it)."""
        return {**self.env, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}

    def _start(self, name: str, head: bool, num_cpus: int) -> Node:
        tmp = self.base / name
        tmp.mkdir(parents=True)
        nm_port = self.ports.one()
        workers = self.ports.range(WORKER_PORTS)
        args = [
            str(Path(sys.executable).with_name("ray")), "start", "--block", "--disable-usage-stats",
            "--node-ip-address=127.0.0.1", f"--num-cpus={num_cpus}", f"--temp-dir={tmp}",
            f"--node-manager-port={nm_port}", f"--object-manager-port={self.ports.one()}",
            f"--min-worker-port={workers}", f"--max-worker-port={workers + WORKER_PORTS - 1}",
            f"--dashboard-agent-listen-port={self.ports.one()}", f"--dashboard-agent-grpc-port={self.ports.one()}",
            f"--runtime-env-agent-port={self.ports.one()}", f"--metrics-export-port={self.ports.one()}",
            "--object-store-memory=100000000",
        ]  # fmt: skip
        if head:
            self.gcs_port = self.ports.one()
            args += ["--head", f"--port={self.gcs_port}", "--include-dashboard=false"]
            if _has_ray_client():  # ray[default] starts a Ray Client server on the head (port 10001 by default)
                args.append(f"--ray-client-server-port={self.ports.one()}")
        else:
            args.append(f"--address={self.address}")
        log = self.base / f"{name}.log"
        with log.open("wb") as fh:
            proc = subprocess.Popen(args, env=self.env, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
        node = Node(name, proc, tmp, nm_port, log)
        self.nodes.append(node)
        return node

    def start(self, workers: int = 2, timeout: float = 90.0) -> None:
        """A head and ``workers`` worker nodes, one CPU each, started one after the other; returns once every
        raylet has registered. A node that fails to start (a port taken meanwhile, a raylet that did not register
        in Ray's 30 s on a loaded machine) is stopped and started once more on fresh ports."""
        self._start_node("head", True, timeout)
        for k in range(workers):
            self._start_node(f"w{k + 1}", False, timeout)

    def _start_node(self, name: str, head: bool, timeout: float) -> Node:
        for attempt in (1, 2):
            node = self._start(name if attempt == 1 else f"{name}-retry", head, 1)
            try:
                self._wait_raylet(node, timeout)
            except RuntimeError:
                if attempt == 2:
                    raise
                self._stop_nodes([node])
                self.nodes.remove(node)
                continue
            node.name = name
            return node
        raise AssertionError("unreachable")

    def _wait_raylet(self, node: Node, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if node.proc.poll() is not None:
                raise RuntimeError(f"ray start of {node.name} exited:\n{node.log.read_text()[-3000:]}")
            # `ray start --block` prints this once its raylet has registered with the GCS
            if node.node_id() and "--block" in node.log.read_text(errors="replace"):
                return
            time.sleep(0.3)
        raise RuntimeError(f"the raylet of {node.name} did not start in {timeout:.0f} s")

    def node(self, name: str) -> Node:
        return next(n for n in self.nodes if n.name == name)

    def kill_raylet(self, name: str) -> int:
        """SIGKILL the raylet of one node (a lost node); returns its PID."""
        pid = self.node(name).raylet_pid()
        assert pid is not None, f"node {name} has no raylet"
        os.kill(pid, signal.SIGKILL)
        return pid

    def stop(self) -> None:
        """Stop every process this cluster started, by its process groups (SIGTERM, then SIGKILL)."""
        self._stop_nodes(self.nodes)

    @staticmethod
    def _stop_nodes(nodes: list[Node]) -> None:
        for sig, wait in ((signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
            pids = {p for n in nodes for p in n.processes()}
            for node in nodes:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(node.proc.pid, sig)
            for pid in pids:  # descendants that left the group
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.kill(pid, sig)
            deadline = time.monotonic() + wait
            while time.monotonic() < deadline and any(alive(p) for p in pids):
                time.sleep(0.2)
            for node in nodes:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    node.proc.wait(timeout=0.1)
            if not any(alive(p) for p in pids):
                break


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "cluster: starts a Ray cluster of separate `ray start` nodes on loopback (about 2 minutes)"
    )


@pytest.fixture
def loopback_cluster() -> Iterator[LoopbackCluster]:
    """A :class:`LoopbackCluster` (not started: the test calls ``start``) with token authentication on, in a short
    temp folder (Ray's socket paths are limited to 107 bytes); stopped and removed afterwards."""
    pytest.importorskip("ray")
    base = Path(tempfile.mkdtemp(prefix="arc-", dir="/tmp"))
    (base / "home").mkdir()
    cluster = LoopbackCluster(base, token=secrets.token_hex(32))
    try:
        yield cluster
    finally:
        cluster.stop()
        shutil.rmtree(base, ignore_errors=True)
