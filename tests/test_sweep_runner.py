"""The sweep engine on a local Ray: tiny sweeps finish with DONE.json and metrics in every run folder; a worker
killed mid-run, a failing run and an interrupted sweep resume without losing anything, under the retry cap.

One local Ray (2 CPUs) serves the module; run functions come from :mod:`deep.sweep.testing` (importable by the
workers) unless ``deep.train`` exists, for the test of the default run function.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from deep.sweep.cli import main
from deep.sweep.cluster import local_ray_env, start_local_ray
from deep.sweep.config import SweepConfig, load_config, parse_config
from deep.sweep.runfns import decomposition_run, make_train_config, train_run
from deep.sweep.runner import (
    DONE,
    FAILED,
    execute_run,
    ray_temp_dir,
    run_state,
    run_sweep,
)
from deep.sweep.testing import fake_run
from deep.sweep.worker import RunFolderError

ray = pytest.importorskip("ray")


def default_sigint() -> None:
    """In the child before exec: SIGINT back to its default (a pytest-xdist worker may run with it ignored, and an
    ignored signal is inherited across exec, so the interrupted sweep would never see its Ctrl-C)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)

ROOT = Path(__file__).resolve().parents[1]
FAKE = "deep.sweep.testing:fake_run"
SMOKE = ROOT / "configs" / "smoke.toml"
RESUMABLE = "deep.sweep.testing:resumable_fake_run"


@pytest.fixture(scope="module")
def local_ray(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """One local Ray with 2 CPUs for the module (run_sweep reuses an initialised Ray and leaves it running).

    Started as the engine starts its own: ``ray`` is imported already (above), so the authentication mode it read
    then stays, and :func:`start_local_ray` gives client and cluster one token (Ray 2.61 enables token
    authentication; setting ``RAY_AUTH_MODE=disabled`` after ``import ray`` made every test error in ray.init).
    """
    saved = dict(os.environ)
    base = tmp_path_factory.mktemp("ray")
    tmp = ray_temp_dir(base)
    start_local_ray(tmp, num_cpus=2, logging_level="ERROR")
    yield
    ray.shutdown()
    os.environ.clear()
    os.environ.update(saved)
    if tmp.parent == Path("/tmp"):
        shutil.rmtree(tmp, ignore_errors=True)


def _config(marker_dir: Path, extra_grids: list[dict[str, Any]] | None = None, **fixed: Any) -> SweepConfig:
    grids = [{"env": ["simple_spread"], "algo": ["are_ac", "maddpg"], "seed": [111, 112]}, *(extra_grids or [])]
    return parse_config(
        {
            "sweep": {"name": "tiny"},
            "fixed": {"episodes": 4, "eval_every": 2, "marker_dir": str(marker_dir), **fixed},
            "grid": grids,
        }
    )


def _snapshot(run_dir: Path) -> dict[str, tuple[int, bytes]]:
    """mtime (ns) and bytes of every file in a run folder, recursively."""
    return {
        str(p.relative_to(run_dir)): (p.stat().st_mtime_ns, p.read_bytes()) for p in run_dir.rglob("*") if p.is_file()
    }


def _assert_done(run_dir: Path) -> dict[str, Any]:
    assert (run_dir / DONE).is_file(), f"{run_dir.name}: no DONE.json"
    assert (run_dir / "metrics.csv").is_file(), f"{run_dir.name}: no metrics.csv"
    assert (run_dir / "params.json").is_file()
    assert not (run_dir / FAILED).exists()
    done: dict[str, Any] = json.loads((run_dir / DONE).read_text())
    return done


def test_tiny_sweep_every_run_done(local_ray: None, tmp_path: Path) -> None:
    home_results = Path.home() / "ray_results"
    had_results = home_results.exists()
    cfg = _config(tmp_path / "markers")
    res = run_sweep(cfg, tmp_path / "sweep", run_fn=FAKE, progress=False)
    assert res.ok and len(res.done) == 4 and res.ran and not res.failed
    for rid in cfg.run_ids:
        run_dir = tmp_path / "sweep" / "runs" / rid
        done = _assert_done(run_dir)
        assert done["attempt"] == 1 and done["summary"]["episodes"] == 4
        assert json.loads((run_dir / "params.json").read_text())["params"]["seed"] in (111, 112)
        assert "fake_run:" in (run_dir / "attempt-1" / "log.txt").read_text()  # stdout goes to the attempt's log
    record = json.loads((tmp_path / "sweep" / "sweep.json").read_text())
    assert [r["run_id"] for r in record["runs"]] == list(cfg.run_ids)
    summary = json.loads((tmp_path / "sweep" / "summary.json").read_text())
    assert summary["counts"] == {"done": 4}
    assert had_results or not home_results.exists(), "the sweep wrote to ~/ray_results"
    # a second run on the same folder needs --resume; with it, nothing is rerun
    with pytest.raises(ValueError, match="--resume"):
        run_sweep(cfg, tmp_path / "sweep", run_fn=FAKE, progress=False)
    again = run_sweep(cfg, tmp_path / "sweep", run_fn=FAKE, progress=False, resume=True)
    assert again.ok and again.ran == () and len(again.skipped) == 4


def test_killed_worker_then_resume_keeps_finished_runs(local_ray: None, tmp_path: Path) -> None:
    victim = {"group": "victim", "env": ["simple_spread"], "algo": ["are_ac"], "seed": [111], "crash": ["once"]}
    cfg = _config(tmp_path / "markers", [victim])
    out = tmp_path / "sweep"
    first = run_sweep(cfg, out, run_fn=FAKE, max_retries=0, progress=False)
    assert not first.ok and len(first.done) == 4
    (state,) = first.failed
    assert state.run_id.startswith("victim__") and state.kind == "worker_died" and state.attempts == 1
    assert "WorkerCrashedError" in (state.error or "")
    assert not (out / "runs" / state.run_id / "metrics.csv").exists()  # outputs only once the run succeeded
    assert state.run_id in first.gave_up  # 1 attempt is the cap with max_retries=0
    assert "retry cap reached" in first.describe() and state.run_id in first.describe()
    victim_dir = out / "runs" / state.run_id
    failed = json.loads((victim_dir / FAILED).read_text())
    assert failed["kind"] == "worker_died" and failed["started"] and failed["host"]
    finished = {rid: _snapshot(out / "runs" / rid) for rid in first.done}
    # resuming under the same cap does not retry it
    capped = run_sweep(cfg, out, run_fn=FAKE, max_retries=0, resume=True, progress=False)
    assert capped.ran == () and capped.gave_up == (state.run_id,)
    # a higher cap retries it, and only it
    second = run_sweep(cfg, out, run_fn=FAKE, max_retries=1, resume=True, progress=False)
    assert second.ok and second.ran == (state.run_id,) and set(second.skipped) == set(first.done)
    done = _assert_done(victim_dir)
    assert done["attempt"] == 2
    assert json.loads((victim_dir / "attempt-1" / FAILED).read_text())["kind"] == "worker_died"  # history kept
    assert (victim_dir / "attempt-1" / "partial" / "config.json").is_file()  # what the dead attempt left
    assert not (victim_dir / "work").exists()
    for rid, snap in finished.items():
        assert _snapshot(out / "runs" / rid) == snap, f"finished run {rid} was touched by the resume"


def test_worker_death_is_retried_within_one_invocation(local_ray: None, tmp_path: Path) -> None:
    cfg = parse_config(
        {
            "sweep": {"name": "t"},
            "fixed": {"marker_dir": str(tmp_path / "markers"), "crash": "once"},
            "grid": {"env": ["simple_spread"], "algo": ["are_ac"], "seed": [1]},
        }
    )
    res = run_sweep(cfg, tmp_path / "sweep", run_fn=FAKE, max_retries=1, progress=False)
    assert res.ok
    assert _assert_done(tmp_path / "sweep" / "runs" / cfg.run_ids[0])["attempt"] == 2


def test_resumable_run_fn_continues_from_what_the_dead_attempt_left(local_ray: None, tmp_path: Path) -> None:
    cfg = parse_config(
        {
            "sweep": {"name": "t"},
            "fixed": {"marker_dir": str(tmp_path / "markers"), "crash": "once"},
            "grid": {"env": ["simple_spread"], "algo": ["are_ac"], "seed": [1]},
        }
    )
    res = run_sweep(cfg, tmp_path / "sweep", run_fn=RESUMABLE, max_retries=1, progress=False)
    run_dir = tmp_path / "sweep" / "runs" / cfg.run_ids[0]
    done = _assert_done(run_dir)
    assert res.ok and done["attempt"] == 2 and done["summary"]["resumed"] and done["resumes_work"]
    assert (run_dir / "progress.json").is_file() and not (run_dir / "attempt-1" / "partial").exists()


def test_failing_run_respects_the_retry_cap(local_ray: None, tmp_path: Path) -> None:
    bad = {"group": "bad", "env": ["simple_spread"], "algo": ["maddpg"], "seed": [7], "fail": ["always"]}
    cfg = _config(tmp_path / "markers", [bad])
    out = tmp_path / "sweep"
    rid = cfg.run_ids[-1]
    # an exception is not retried within the invocation (usually deterministic) ...
    first = run_sweep(cfg, out, run_fn=FAKE, max_retries=1, progress=False)
    assert [s.run_id for s in first.failed] == [rid] and first.failed[0].attempts == 1
    assert first.failed[0].kind == "exception" and "told to fail" in (first.failed[0].error or "")
    failed = json.loads((out / "runs" / rid / FAILED).read_text())
    assert failed["error_type"] == "RuntimeError" and "Traceback" in failed["traceback"]
    # ... but by --resume, up to 1 + max_retries attempts in all, counted in the run folder
    second = run_sweep(cfg, out, run_fn=FAKE, max_retries=1, resume=True, progress=False)
    assert second.ran == (rid,) and second.failed[0].attempts == 2 and second.gave_up == (rid,)
    third = run_sweep(cfg, out, run_fn=FAKE, max_retries=1, resume=True, progress=False)
    assert third.ran == () and third.gave_up == (rid,)
    assert sorted(p.name for p in (out / "runs" / rid).iterdir() if p.name.startswith("attempt-")) == [
        "attempt-1",
        "attempt-2",
    ]
    assert "attempts 2/2 (retry cap reached)" in third.describe()


def test_resume_refuses_changed_parameters(local_ray: None, tmp_path: Path) -> None:
    run_sweep(_config(tmp_path / "m"), tmp_path / "sweep", run_fn=FAKE, progress=False)
    with pytest.raises(ValueError, match="episodes differ"):
        run_sweep(_config(tmp_path / "m", episodes=5), tmp_path / "sweep", run_fn=FAKE, resume=True, progress=False)


def test_interrupted_sweep_resumes(local_ray: None, tmp_path: Path) -> None:
    """Ctrl-C (SIGINT) a sweep driver in another process while one run hangs; resume finishes it."""
    cfg_file = tmp_path / "s.toml"
    cfg_file.write_text(
        f'[sweep]\nname = "intr"\n[fixed]\nenv = "simple_spread"\nalgo = "are_ac"\nmarker_dir = "{tmp_path / "m"}"\n'
        '[[grid]]\nseed = [1, 2]\n[[grid]]\ngroup = "slow"\nseed = [3]\nhang = ["once"]\n'
    )
    out = tmp_path / "sweep"
    cfg = load_config(cfg_file)
    slow = next(r for r in cfg.run_ids if r.startswith("slow"))
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "deep.sweep", "sweep", str(cfg_file), "--out", str(out), "--run-fn", FAKE,
           "--no-progress", "--num-cpus", "2"]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            preexec_fn=default_sigint)
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            if (out / "runs" / slow / "attempt-1" / "STARTED.json").exists() and all(
                (out / "runs" / r / DONE).exists() for r in cfg.run_ids if r != slow
            ):
                break
            assert proc.poll() is None, proc.communicate()[0]
            time.sleep(0.2)
        else:
            pytest.fail("the sweep did not reach the hanging run in time")
        assert any((ray_temp_dir(out) / "ray").glob("session_*"))
        # Ray makes its temp root 0777; the engine's folder around it stays private
        assert ray_temp_dir(out).stat().st_mode & 0o777 == 0o700
        proc.send_signal(signal.SIGINT)
        output, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        shutil.rmtree(ray_temp_dir(out), ignore_errors=True)
    assert proc.returncode == 130, output
    assert "interrupted" in output
    # the driver started its own local Ray: its files by the sweep, or (the path too long for Ray's sockets)
    # under /tmp/ray-<hash> with a symlink in the sweep folder
    assert (out / "ray_tmp").is_symlink() == (ray_temp_dir(out) != out / "ray_tmp")
    state = run_state(out / "runs" / slow)
    assert state.status == "interrupted" and state.attempts == 1
    finished = {r: _snapshot(out / "runs" / r) for r in cfg.run_ids if r != slow}
    res = run_sweep(cfg, out, run_fn=FAKE, resume=True, progress=False)
    assert res.ok and res.ran == (slow,)
    assert _assert_done(out / "runs" / slow)["attempt"] == 2
    assert all(_snapshot(out / "runs" / r) == snap for r, snap in finished.items())


def test_cli_sweep_exit_code_failures_and_report(
    local_ray: None, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``python -m deep.sweep sweep`` (the functions the main CLI calls): exit code 1 with a failure listed, then
    ``report``."""
    cfg = tmp_path / "cli.toml"
    # the smoke sweep and one more grid whose run always fails: exit code 1 and the failure listed with its reason
    text = SMOKE.read_text().replace('name = "smoke"', 'name = "cli"').replace("[grid]", "[[grid]]")
    cfg.write_text(text + '\n[[grid]]\ngroup = "bad"\nalgo = ["iom"]\nseed = [1]\nfail = ["always"]\n')
    out = tmp_path / "sweep"
    code = main(["sweep", str(cfg), "--out", str(out), "--run-fn", FAKE, "--no-progress"])
    text = capsys.readouterr().out
    assert code == 1, text
    assert "4/5 runs done" in text and "bad__algo=iom__seed=1" in text and "told to fail" in text
    for rid in ("algo=are_ac__seed=111", "algo=are_ac__seed=112", "algo=maddpg__seed=111", "algo=maddpg__seed=112"):
        assert (out / "runs" / rid / DONE).is_file() and (out / "runs" / rid / "metrics.csv").is_file()
    assert main(["report", str(out)]) == 0
    assert "report written to" in capsys.readouterr().out
    report = (out / "report" / "report.md").read_text()
    assert "| ARE-AC | **" in report and (out / "report" / "table1.csv").is_file()
    assert (out / "report" / "curves_tabular-matching_pennies.png").is_file()


def test_execute_run_records_outcomes_without_ray(tmp_path: Path) -> None:
    run_dir = tmp_path / "r"
    run_dir.mkdir()
    spec = {"run_id": "r", "params": {"env": "simple_spread", "algo": "are_ac", "seed": 1, "episodes": 2}}
    out = execute_run(fake_run, spec, run_dir, 1)
    assert out["status"] == "done" and (run_dir / "metrics.csv").exists() and (run_dir / "config.json").exists()
    assert sorted(p.name for p in (run_dir / "attempt-1").iterdir()) == ["STARTED.json", "log.txt"]
    assert sorted(p.name for p in run_dir.iterdir()) == [
        "DONE.json", "attempt-1", "config.json", "metrics.csv"
    ]  # fmt: skip

    def writes_reserved(params: dict[str, Any], d: Path) -> dict[str, Any]:
        (d / "DONE.json").write_text("{}")
        return {}

    other = tmp_path / "o"
    other.mkdir()
    bad = execute_run(writes_reserved, {**spec, "run_id": "o"}, other, 1)
    assert bad["status"] == "failed" and "reserves" in bad["error"]
    assert run_state(other).status == "failed" and not (other / DONE).exists()

    def not_a_mapping(params: dict[str, Any], d: Path) -> Any:
        return 3

    third = tmp_path / "t"
    third.mkdir()
    assert "not a mapping" in execute_run(not_a_mapping, {**spec, "run_id": "t"}, third, 1)["error"]


def test_ray_temp_dir_respects_socket_path_limits(tmp_path: Path) -> None:
    assert ray_temp_dir(Path("/tmp/s")) == Path("/tmp/s/ray_tmp")
    long_dir = tmp_path / ("x" * 80)
    fallback = ray_temp_dir(long_dir)
    assert fallback.parent == Path("/tmp") and fallback.name.startswith("ray-")
    assert fallback == ray_temp_dir(long_dir) and fallback != ray_temp_dir(tmp_path / ("y" * 80))
    worst = str(fallback) + "/ray/session_2026-12-12_19-48-27_070628_4194304/sockets/plasma_store.10"
    assert len(worst.encode()) <= 107
    at_limit = Path("/tmp") / ("z" * (107 - 71 - len("/tmp/") - len("/ray_tmp")))
    assert ray_temp_dir(at_limit) == at_limit / "ray_tmp"
    assert len((str(at_limit / "ray_tmp") + worst[len(str(fallback)) :]).encode()) == 107
    assert ray_temp_dir(Path(str(at_limit) + "z")).parent == Path("/tmp")


def test_local_ray_env_gives_a_token_and_never_changes_the_mode(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A local Ray in token mode (Ray's default) gets a fresh token unless the user has one; nothing is written to
    ~/.ray; RAY_AUTH_MODE is never set or changed."""
    monkeypatch.setenv("HOME", str(tmp_path))
    for var in ("RAY_AUTH_MODE", "RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH"):
        monkeypatch.delenv(var, raising=False)
    added = local_ray_env()
    assert len(added["RAY_AUTH_TOKEN"]) == 64 and os.environ["RAY_AUTH_TOKEN"] == added["RAY_AUTH_TOKEN"]
    assert "RAY_AUTH_MODE" not in os.environ and not (tmp_path / ".ray").exists()
    assert "RAY_AUTH_TOKEN" not in local_ray_env()  # the token of this process is kept
    monkeypatch.delenv("RAY_AUTH_TOKEN")
    (tmp_path / ".ray").mkdir()
    (tmp_path / ".ray" / "auth_token").write_text("f" * 64)
    assert "RAY_AUTH_TOKEN" not in local_ray_env()  # the user's token file is Ray's to read
    (tmp_path / ".ray" / "auth_token").unlink()
    monkeypatch.setenv("RAY_AUTH_MODE", "disabled")
    assert "RAY_AUTH_TOKEN" not in local_ray_env() and os.environ["RAY_AUTH_MODE"] == "disabled"
    monkeypatch.setenv("RAY_AUTH_MODE", "token")
    assert "RAY_AUTH_TOKEN" in local_ray_env() and os.environ["RAY_AUTH_MODE"] == "token"


def test_a_run_folder_the_worker_cannot_write_fails_saying_what_is_needed(tmp_path: Path) -> None:
    spec = {"run_id": "r", "params": {"env": "simple_spread", "algo": "are_ac", "seed": 1}}
    with pytest.raises(RunFolderError, match="filesystem that every node shares"):
        execute_run(fake_run, spec, tmp_path / "not-there" / "r", 1)
    blocker = tmp_path / "file"
    blocker.write_text("a file where the run folder's parent should be")
    with pytest.raises(RunFolderError, match=r"cannot be written on host .*--out"):
        execute_run(fake_run, spec, blocker / "r", 1)


@dataclasses.dataclass
class _FakeTrainConfig:
    env: str
    algo: str
    seed: int
    out: Path
    episodes: int = 10
    device: str = "cpu"


def test_make_train_config_maps_params_and_names_unknown_keys(tmp_path: Path) -> None:
    cfg = make_train_config(_FakeTrainConfig, {"env": "simple_spread", "algo": "iom", "seed": 3}, tmp_path)
    assert cfg == _FakeTrainConfig("simple_spread", "iom", 3, tmp_path)
    with pytest.raises(ValueError, match="'episode_length'"):
        make_train_config(_FakeTrainConfig, {"env": "x", "algo": "y", "seed": 1, "episode_length": 5}, tmp_path)
    with pytest.raises(ValueError, match="set by the sweep engine"):
        make_train_config(_FakeTrainConfig, {"env": "x", "algo": "y", "seed": 1, "out": "/x"}, tmp_path)


def test_default_run_fn_refuses_what_train_config_lacks(tmp_path: Path) -> None:
    """Before any run starts: a parameter TrainConfig has no field for, or one the engine sets, is named."""
    cfg = parse_config(
        {
            "sweep": {"name": "t"},
            "fixed": {"episodes": 2, "no_such_field": 0.5},
            "grid": {"env": ["simple_spread"], "algo": ["are_ac"], "seed": [1]},
        }
    )
    with pytest.raises(ValueError, match="no_such_field"):
        run_sweep(cfg, tmp_path / "s", progress=False)
    assert not (tmp_path / "s" / "runs").exists()
    with pytest.raises(ValueError, match="'resume'"):
            train_run.check({"env": "simple_spread", "algo": "are_ac", "seed": 1, "resume": True})


def test_train_run_resumes_from_a_dead_attempts_checkpoint(tmp_path: Path) -> None:
    """A retry finds deep.train's checkpoint in work/ and continues exactly: 1 + 1 episodes equal 2 straight."""
    params = dict(load_config(ROOT / "configs" / "smoke.toml").runs[0].params)
    straight = tmp_path / "straight"
    straight.mkdir()
    assert not train_run(params, straight)["resumed"]
    work = tmp_path / "work"
    work.mkdir()
    (work / "stale.txt").write_text("left by an attempt that died before its first checkpoint")
    first = train_run({**params, "episodes": 1}, work)  # as if the attempt died after its checkpoint
    assert not first["resumed"] and not (work / "stale.txt").exists()
    second = train_run(params, work)
    assert second["resumed"] and second["episodes"] == 2 and second["status"] == "finished"
    assert second["final_eval"]["eval/return"] == pytest.approx(train_run_final(straight))
    assert (work / "metrics.csv").read_text() == (straight / "metrics.csv").read_text()


def train_run_final(run_dir: Path) -> float:
    return float(json.loads((run_dir / "result.json").read_text())["final_eval"]["eval/return"])


def test_default_run_fn_trains_the_smoke_sweep(local_ray: None, tmp_path: Path) -> None:
    cfg = load_config(ROOT / "configs" / "smoke.toml")
    res = run_sweep(cfg, tmp_path / "smoke", progress=False)
    assert res.ok, res.describe()
    for rid in cfg.run_ids:
        run_dir = tmp_path / "smoke" / "runs" / rid
        done = _assert_done(run_dir)
        assert done["summary"]["status"] == "finished" and done["summary"]["episodes"] == 2
        assert {"config.json", "result.json", "checkpoint.pt", "tb"} <= set(done["files"])
        header = (run_dir / "metrics.csv").read_text().splitlines()[0].split(",")
        assert {"episode", "charts/episodic_return", "eval/return"} <= set(header)




def test_decomposition_runs_feed_figs_6_and_7(local_ray: None, tmp_path: Path) -> None:
    """deep.decomposition as run function on 2 tabular games (tiny budget), then the report's Figs. 6–7 (bars for
    fewer than 3 environments; the radar is tested on synthetic data in test_sweep_report.py)."""
    from deep.sweep.report import build_report

    cfg = parse_config(
        {
            "sweep": {"name": "dec", "run_fn": "deep.sweep.runfns:decomposition_run"},
            "fixed": {
                "algo": "are_ac",
                "train_episodes": 2,
                "rollout_episodes": 1,
                "fit_steps": 5,
                "preset": "tiny",
                "grid_levels": ["none", "high"],
                "episode_length": 5,
            },  # fmt: skip
            "grid": {"env": ["tabular:two_state", "tabular:matching_pennies"], "seed": [1]},
        }
    )
    with pytest.raises(ValueError, match="'episodes'"):
        decomposition_run.check({"env": "tabular:rps", "algo": "are_ac", "seed": 1, "episodes": 3})
    res = run_sweep(cfg, tmp_path / "dec", progress=False)
    assert res.ok, res.describe()
    for rid in cfg.run_ids:
        done = _assert_done_decomposition(tmp_path / "dec" / "runs" / rid)
        assert done["summary"]["settings"] == 4
    rep = build_report(tmp_path / "dec")
    assert {"fig6_decomposition_radar.png", "fig7_decomposition_heatmap.png"} <= set(rep.figures)
    assert "from decomposition analyses" in rep.report.read_text()


def _assert_done_decomposition(run_dir: Path) -> dict[str, Any]:
    assert (run_dir / DONE).is_file() and (run_dir / "decomposition.json").is_file()
    done: dict[str, Any] = json.loads((run_dir / DONE).read_text())
    return done
