"""The ``sweep`` and ``report`` subcommands on their own argparse parser: help, dry run, estimate, bad input.
(A sweep through the command line runs in tests/test_sweep_runner.py, on its Ray.)"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from deep.sweep.cli import add_report_parser, add_sweep_parser, main, run_report_cmd, run_sweep_cmd

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "configs" / "smoke.toml"
FAKE = "deep.sweep.testing:fake_run"


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="are-ref")
    sub = parser.add_subparsers(dest="command")
    add_sweep_parser(sub)
    add_report_parser(sub)
    return parser


def test_subcommands_plug_into_a_parser_and_every_option_has_help() -> None:
    parser = _parser()
    args = parser.parse_args(["sweep", "c.toml", "--resume", "--max-retries", "3", "--address", "auto"])
    assert args.func is run_sweep_cmd and args.resume and args.max_retries == 3 and args.address == "auto"
    args = parser.parse_args(["report", "runs/x", "--ddof", "0"])
    assert args.func is run_report_cmd and args.ddof == 0
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, subparser in sub.choices.items():
        for action in subparser._actions:
            assert action.dest == "help" or action.help, f"{name}: option {action.dest} has no help"


def test_dry_run_lists_runs_and_writes_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "s"
    assert main(["sweep", str(SMOKE), "--dry-run", "--out", str(out), "--run-fn", FAKE]) == 0
    text = capsys.readouterr().out
    assert "4 runs" in text and "would run 4" in text and "algo=maddpg__seed=112" in text
    assert not out.exists()


def test_estimate_prints_cpu_hours(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sweep", str(ROOT / "configs" / "table1.toml"), "--estimate", "--steps-per-second", "1000"]) == 0
    text = capsys.readouterr().out
    # 160 runs × 50 steps × (10 000 episodes + 10 × (100 + 1) evaluation episodes) at 1000 steps/s, 1 CPU each
    steps = 160 * 50 * (10_000 + 10 * 101)
    assert "160 runs" in text and f"{steps / 1000 / 3600:,.1f} CPU-hours" in text
    bench = tmp_path / "bench.json"
    bench.write_text(json.dumps({"*": {"*": 2000}}))
    assert main(["sweep", str(ROOT / "configs" / "table1.toml"), "--estimate", "--steps-per-second", str(bench)]) == 0
    assert f"{steps / 2000 / 3600:,.1f} CPU-hours" in capsys.readouterr().out


def test_bad_input_exits_2_naming_the_problem(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[sweep]\nname = "b"\n[grid]\nenv = ["simple_spread"]\nalgo = ["sac"]\nseed = [1]\n')
    assert main(["sweep", str(bad), "--dry-run"]) == 2
    assert "grid.algo" in capsys.readouterr().err
    assert main(["report", str(tmp_path / "nothing")]) == 2
    assert "not a sweep folder" in capsys.readouterr().err


def test_status_shows_each_run_and_whether_a_sweep_holds_the_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--status`` without Ray: one run done, one whose attempt started (interrupted, or running while a driver
    holds the folder's lock), the others not started."""
    from deep.sweep.config import load_config
    from deep.sweep.runner import _sweep_lock
    from deep.sweep.state import write_json

    out = tmp_path / "s"
    rids = load_config(SMOKE).run_ids
    write_json(out / "runs" / rids[0] / "attempt-1" / "STARTED.json", {"host": "h1", "node_id": "abcdef0123456789"})
    write_json(out / "runs" / rids[0] / "DONE.json", {"attempt": 1})
    write_json(out / "runs" / rids[1] / "attempt-1" / "STARTED.json", {"host": "h2", "node_id": "99"})
    assert main(["sweep", str(SMOKE), "--status", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "no sweep is running" in text and "1 done, 1 interrupted, 2 pending" in text
    assert f"{rids[0]}  done, 1 attempt(s)  host h1 node abcdef012345" in text
    assert f"{rids[1]}  interrupted, 1 attempt(s)  host h2 node 99  interrupted:" in text
    with _sweep_lock(out):
        assert main(["sweep", str(SMOKE), "--status", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "a sweep is running on it" in text and f"{rids[1]}  running, 1 attempt(s)  host h2 node 99\n" in text


def test_estimate_never_assumes_a_throughput(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Without --steps-per-second and without the measured file, --estimate refuses (exit 2) naming both fixes;
    with the file (as benchmarks/bench_deep.py --json writes it) it reads it by default and says so."""
    from deep.sweep import estimate

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(estimate, "default_throughput_file", lambda: None)
    table1 = str(ROOT / "configs" / "table1.toml")
    assert main(["sweep", table1, "--estimate"]) == 2
    err = capsys.readouterr().err
    assert "assumes none" in err and "benchmarks.bench_deep --json" in err and "--steps-per-second" in err
    written = estimate.write_throughput(tmp_path / estimate.THROUGHPUT_FILE, {"*": {"*": 2000.0}}, how="test")
    monkeypatch.setattr(estimate, "default_throughput_file", lambda: written)
    assert main(["sweep", table1, "--estimate"]) == 0
    out = capsys.readouterr().out
    steps = 160 * 50 * (10_000 + 10 * 101)
    assert f"{steps / 2000 / 3600:,.1f} CPU-hours" in out
    assert "measured by benchmarks/bench_deep.py" in out and str(written) in out
    assert main(["sweep", table1, "--estimate", "--steps-per-second", "1000"]) == 0
    assert "(given: --steps-per-second)" in capsys.readouterr().out
