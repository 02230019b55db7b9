"""Tests of tabular.cli: the ``solve`` subcommand on a plain argparse parser."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from are_ref import games
from tabular.cli import add_solve_parser, run_solve


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="are-ref")
    sub = p.add_subparsers(dest="command", required=True)
    add_solve_parser(sub)
    return p


def run(argv: list[str]) -> int:
    args = parser().parse_args(argv)
    assert args.func is run_solve
    return int(args.func(args))


def test_builtin_game_prints_the_table_and_certificate(capsys: pytest.CaptureFixture[str]) -> None:
    code = run(["solve", "biased_rps", "--family", "kl", "--rho-int", "0.5", "--rho-env", "0.5",
                "--structure", "rectangular", "--no-progress"])
    out = capsys.readouterr().out
    assert code == 0
    assert "paper" in out and "robust value" in out and "0.625000" in out
    assert "certificate" in out and "certified: yes" in out and "converged: yes" in out


def test_json_is_written_and_loadable(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out_file = tmp_path / "out.json"
    code = run(["solve", "random", "--param", "n_agents=1", "--param", "n_states=3", "--param", "seed=2",
                "--rho-env", "0.3", "--rho-int", "off", "--json", str(out_file), "--no-progress"])
    assert code == 0
    data = json.loads(out_file.read_text())
    assert data["method"] == "best_response" and data["converged"] is True
    assert data["spec"] == {"family": "kl", "rho_int": None, "rho_env": 0.3, "structure": "rectangular",
                            "perturb_own": False}
    pol = np.asarray(data["policy"][0])
    assert pol.shape == (3, 2) and np.allclose(pol.sum(axis=1), 1.0)
    assert len(data["values"][0]) == 3 and data["exploitability"]["certified"] is True


def test_perturb_own_kl_reports_what_pure_search_decided(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """perturb_own with kl runs pure_search; its existence status reaches the printed certificate and --json, and
    equals solve_are's own (matching pennies: no pure ARE, the uniform profile is a mixed one; docs/tabular.md)."""
    from are_ref import UncertaintySpec
    from tabular.are import solve_are

    out_file = tmp_path / "mp.json"
    code = run(["solve", "matching_pennies", "--family", "kl", "--rho-int", "0.5", "--rho-env", "off",
                "--perturb-own", "--json", str(out_file), "--no-progress"])
    data = json.loads(out_file.read_text())
    direct = solve_are(games.make("matching_pennies"), UncertaintySpec(family="kl", rho_int=0.5, perturb_own=True))
    assert data["method"] == direct.method == "pure_search"
    assert data["existence"] == direct.existence != ""
    assert code == (0 if direct.converged else 1) and data["converged"] is direct.converged
    assert f"existence: {direct.existence}" in capsys.readouterr().out


def test_game_file_round_trip(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "mp.json"
    games.make("matching_pennies", gamma=0.5).save(path)
    assert run(["solve", str(path), "--no-progress"]) == 0
    assert "matcher" in capsys.readouterr().out


def test_bad_game_file_is_exit_2_with_the_path(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "broken.json"
    bad.write_text("{ not json")
    assert run(["solve", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert str(bad) in err and err.startswith("are-ref solve: error:") and "\n" not in err
    missing = tmp_path / "missing.json"
    assert run(["solve", str(missing)]) == 2
    assert str(missing) in capsys.readouterr().err


def test_bad_spec_and_parameters_are_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["solve", "random", "--param", "bogus=1"]) == 2
    assert "bogus" in capsys.readouterr().err
    assert run(["solve", "coordination", "--method", "minimax"]) == 2
    assert "zero-sum" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        parser().parse_args(["solve", "rps", "--rho-int", "-1"])
    assert exc.value.code == 2
    assert "radius" in capsys.readouterr().err
