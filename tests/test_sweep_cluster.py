"""The sweep on a real Ray cluster (issue 17): a head and two worker nodes started as separate ``ray start``
processes on 127.0.0.1, one CPU each, token authentication on, and ``are-ref sweep --address`` against them.

One test walks the whole path on one cluster (a cluster takes ~10 s to start on the shared 2-core VM, and the
phases build on one another), each phase with its own sweep folder:

1. authentication: without the token the sweep exits 2 naming ``RAY_AUTH_TOKEN``; with a wrong one likewise;
2. ``configs/smoke.toml`` (deep.train) with the token: every run done, on more than one node (the node id each
   run recorded in DONE.json), and ``are-ref report`` reads the folder;
3. node loss: the raylet of the worker node holding a running run is SIGKILLed; the sweep still finishes every
   run, the lost run is retried on another node and resumes from its last checkpoint, and no finished run is
   re-run;
4. the driver killed (SIGKILL) mid-sweep, then ``are-ref sweep --resume`` against the cluster: the interrupted
   runs resume from their checkpoints, the finished ones are untouched.

Every process is stopped by the process groups the fixture started (see ``conftest.py``).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from conftest import LoopbackCluster, alive

from deep.sweep.config import load_config
from deep.sweep.runner import DONE, FAILED, STARTED

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "configs" / "smoke.toml"
CHECKPOINTED = "deep.sweep.testing:checkpointed_fake_run"


def _are_ref() -> list[str]:
    script = Path(sys.executable).with_name("are-ref")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "are_ref.cli"]


def _sweep_cmd(config: Path, out: Path, address: str, *extra: str) -> list[str]:
    return [*_are_ref(), "sweep", str(config), "--out", str(out), "--address", address, "--no-progress", *extra]


def _run(cmd: list[str], env: dict[str, str], timeout: float = 240) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)


def _json(path: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads(path.read_text())
    return data


def _wait(what: str, cond: Callable[[], Any], timeout: float, proc: subprocess.Popen[str] | None = None) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        if proc is not None and proc.poll() is not None:
            pytest.fail(f"the sweep exited ({proc.returncode}) before {what}:\n{proc.communicate()[0][-4000:]}")
        time.sleep(0.2)
    pytest.fail(f"timed out waiting for {what}")


def _snapshot(run_dir: Path) -> dict[str, tuple[int, bytes]]:
    return {
        str(p.relative_to(run_dir)): (p.stat().st_mtime_ns, p.read_bytes()) for p in run_dir.rglob("*") if p.is_file()
    }


def _checkpointed_config(path: Path, name: str, short: int, long: int, steps: int, step_s: float) -> Path:
    """A sweep of ``short`` 2-step runs (listed first, so that they finish early) and ``long`` runs of ``steps``
    steps of ``step_s`` seconds, with checkpoints (deep.sweep.testing:checkpointed_fake_run)."""
    path.write_text(
        f'[sweep]\nname = "{name}"\nrun_fn = "{CHECKPOINTED}"\nmax_retries = 2\n'
        '[fixed]\nenv = "simple_spread"\nalgo = "are_ac"\nepisodes = 4\n'
        f'[[grid]]\ngroup = "short"\nseed = {list(range(1, short + 1))}\nsteps = [2]\nstep_s = [0.1]\n'
        f'[[grid]]\ngroup = "long"\nseed = {list(range(100, 100 + long))}\nsteps = [{steps}]\nstep_s = [{step_s}]\n'
    )
    return path


def _step(run_dir: Path) -> int:
    """The last checkpointed step of a run in flight (0 when none)."""
    try:
        return int(_json(run_dir / "work" / "checkpoint.json")["step"])
    except (OSError, ValueError, KeyError):
        return 0


def _started(run_dir: Path, attempt: int) -> dict[str, Any] | None:
    try:
        return _json(run_dir / f"attempt-{attempt}" / STARTED)
    except (OSError, ValueError):
        return None


def _assert_resumed(run_dir: Path, at_least: int, lost_node: str | None = None) -> dict[str, Any]:
    """The run is done in attempt 2, which resumed from attempt 1's checkpoint (step ≥ ``at_least``) and ran every
    step after it once."""
    done = _json(run_dir / DONE)
    assert done["attempt"] == 2, done
    assert done["summary"]["resumed_from"] >= at_least, done["summary"]
    first = _json(run_dir / "attempt-1" / STARTED)
    if lost_node is not None:
        assert first["node_id"] == lost_node and done["node_id"] != lost_node
    lines = [line.split() for line in (run_dir / "steps.log").read_text().splitlines()]
    steps = [int(s) for s, _ in lines]
    resumed_from = done["summary"]["resumed_from"]
    # steps up to the checkpoint by attempt 1 only, the rest by attempt 2 (a step after the last checkpoint may
    # appear twice: logged, then killed before its checkpoint)
    assert sorted(set(steps)) == list(range(1, done["summary"]["steps"] + 1))
    assert all(pid == str(first["pid"]) for s, pid in lines if int(s) <= resumed_from)
    assert all(pid == str(done["pid"]) for s, pid in lines[steps.index(resumed_from) + 1 :])
    return done


@pytest.mark.cluster
def test_cluster_sweep_authentication_node_loss_and_driver_kill(
    loopback_cluster: LoopbackCluster, tmp_path: Path
) -> None:
    timings: dict[str, float] = {}
    t0 = time.monotonic()
    cluster = loopback_cluster
    cluster.start(workers=2)
    timings["start 3 nodes"] = time.monotonic() - t0
    node_ids = {n.name: n.node_id() for n in cluster.nodes}
    assert len(set(node_ids.values())) == 3 and all(node_ids.values())
    env = cluster.driver_env

    # 1. authentication: the cluster's own, never disabled; a missing or wrong token is named
    t = time.monotonic()
    tiny = tmp_path / "tiny.toml"
    tiny.write_text(
        '[sweep]\nname = "tiny"\nrun_fn = "deep.sweep.testing:fake_run"\n'
        '[fixed]\nenv = "simple_spread"\nalgo = "are_ac"\n[grid]\nseed = [1]\n'
    )
    no_token = {k: v for k, v in env.items() if k != "RAY_AUTH_TOKEN"}
    res = _run(_sweep_cmd(tiny, tmp_path / "no_token", cluster.address), no_token, timeout=120)
    assert res.returncode == 2, res.stdout + res.stderr
    assert "requires token authentication" in res.stderr and "this client has no token" in res.stderr, res.stderr
    assert "RAY_AUTH_TOKEN" in res.stderr and "ray get-auth-token" in res.stderr
    assert not (tmp_path / "no_token" / "runs").exists() or not any((tmp_path / "no_token" / "runs").iterdir())
    wrong = {**env, "RAY_AUTH_TOKEN": "0" * 64}
    res = _run(_sweep_cmd(tiny, tmp_path / "wrong_token", cluster.address), wrong, timeout=120)
    assert res.returncode == 2 and "the token may be wrong" in res.stderr, res.stdout + res.stderr
    res = _run(_sweep_cmd(tiny, tmp_path / "token", cluster.address), env, timeout=120)
    assert res.returncode == 0 and "1/1 runs done" in res.stdout, res.stdout + res.stderr
    timings["auth refusals"] = time.monotonic() - t

    # 2. the smoke sweep (deep.train) on the cluster, then the report
    t = time.monotonic()
    out = tmp_path / "smoke"
    res = _run(_sweep_cmd(SMOKE, out, cluster.address), env)
    assert res.returncode == 0, res.stdout + res.stderr
    smoke = load_config(SMOKE)
    landed = {_json(out / "runs" / rid / DONE)["node_id"] for rid in smoke.run_ids}
    assert landed <= set(node_ids.values()) and len(landed) >= 2, landed
    for rid in smoke.run_ids:
        assert (out / "runs" / rid / "result.json").is_file() and (out / "runs" / rid / "metrics.csv").is_file()
    timings["smoke sweep (4 deep.train runs)"] = time.monotonic() - t
    t = time.monotonic()
    rep = _run([*_are_ref(), "report", str(out)], env)
    assert rep.returncode == 0, rep.stdout + rep.stderr
    assert "| ARE-AC |" in (out / "report" / "report.md").read_text()
    timings["report"] = time.monotonic() - t

    # 3. node loss: kill the raylet of the worker node that holds a running long run, once a run is done
    t = time.monotonic()
    cfg_path = _checkpointed_config(tmp_path / "loss.toml", "loss", short=2, long=4, steps=14, step_s=0.4)
    cfg = load_config(cfg_path)
    out = tmp_path / "loss"
    runs = out / "runs"
    proc = subprocess.Popen(_sweep_cmd(cfg_path, out, cluster.address), cwd=ROOT, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)  # fmt: skip
    victim_node = node_ids["w2"]
    long_ids = [r for r in cfg.run_ids if r.startswith("long")]

    def victim_ready() -> str | None:
        if not any((runs / r / DONE).exists() for r in cfg.run_ids):
            return None
        for rid in long_ids:
            started = _started(runs / rid, 1)
            if started and started["node_id"] == victim_node and _step(runs / rid) >= 3:
                return rid
        return None

    try:
        victim = _wait("a long run with a checkpoint on node w2", victim_ready, 150, proc)
        done_before = {r: _snapshot(runs / r) for r in cfg.run_ids if (runs / r / DONE).exists()}
        checkpoint = _step(runs / victim)
        cluster.kill_raylet("w2")
        output, _ = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, output
    for rid in cfg.run_ids:
        assert (runs / rid / DONE).is_file(), f"{rid} not done:\n{output}"
    failed = _json(runs / victim / "attempt-1" / FAILED)
    assert failed["kind"] == "worker_died" and failed["node_id"] == victim_node
    _assert_resumed(runs / victim, checkpoint, lost_node=victim_node)
    for rid, snap in done_before.items():
        assert _snapshot(runs / rid) == snap, f"finished run {rid} was touched"
        assert not (runs / rid / "attempt-2").exists()
    timings["node loss sweep"] = time.monotonic() - t

    # 4. the driver killed mid-sweep, then --resume against the cluster
    t = time.monotonic()
    cfg_path = _checkpointed_config(tmp_path / "driver.toml", "driver", short=1, long=2, steps=20, step_s=0.4)
    cfg = load_config(cfg_path)
    out = tmp_path / "driver"
    runs = out / "runs"
    long_ids = [r for r in cfg.run_ids if r.startswith("long")]
    proc = subprocess.Popen(_sweep_cmd(cfg_path, out, cluster.address), cwd=ROOT, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)  # fmt: skip
    try:
        def mid_sweep() -> bool:
            return any((runs / r / DONE).exists() for r in cfg.run_ids) and any(_step(runs / r) >= 3 for r in long_ids)

        _wait("a finished run and a checkpoint of a long one", mid_sweep, 150, proc)
        os.kill(proc.pid, signal.SIGKILL)
        proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    # Ray ends the tasks of a dead driver (their workers exit); wait for that before resuming
    orphans = [s for s in (_started(runs / r, 1) for r in long_ids) if s]
    _wait("the dead driver's workers to exit", lambda: not any(alive(int(s["pid"])) for s in orphans), 60)
    done_before = {r: _snapshot(runs / r) for r in cfg.run_ids if (runs / r / DONE).exists()}
    checkpoints = {r: _step(runs / r) for r in long_ids if r not in done_before and _step(runs / r)}
    assert done_before and checkpoints and max(checkpoints.values()) >= 3
    res = _run(_sweep_cmd(cfg_path, out, cluster.address, "--resume"), env)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "retrying" in res.stdout and "interrupted" in res.stdout
    for rid, step in checkpoints.items():
        _assert_resumed(runs / rid, step)
    for rid, snap in done_before.items():
        assert _snapshot(runs / rid) == snap, f"finished run {rid} was touched by the resume"
    timings["driver kill + resume"] = time.monotonic() - t
    timings["total (before teardown)"] = time.monotonic() - t0
    print("cluster test timings (s): " + ", ".join(f"{k} {v:.1f}" for k, v in timings.items()))
