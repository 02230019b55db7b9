"""The ``are-ref`` command line: each subcommand works, and bad input gets exit code 2 and a named problem."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from are_ref import games, load_game
from are_ref.cli import build_parser, main, parse_params


def test_game_describes_builtin(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["game", "biased_rps"]) == 0
    out = capsys.readouterr().out
    assert "biased_rps" in out
    assert "3" in out


def test_game_list(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["game", "--list"]) == 0
    out = capsys.readouterr().out
    for name in games.names():
        assert name in out


def test_game_params_and_save_round_trip(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    target = tmp_path / "pursuit.npz"
    assert main(["game", "pursuit", "--param", "slip=0.2", "--save", str(target)]) == 0
    assert load_game(target) == games.make("pursuit", slip=0.2)
    assert main(["game", str(target)]) == 0
    assert "pursuit" in capsys.readouterr().out


def test_game_bad_file_names_the_path(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "broken.json"
    bad.write_text("{ not json")
    assert main(["game", str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err


def test_game_missing_file_and_unknown_name(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["game", "no_such_file.json"]) == 2
    assert "no such game file" in capsys.readouterr().err
    assert main(["game", "not_a_game"]) == 2
    err = capsys.readouterr().err
    assert "built-in" in err and "matching_pennies" in err


def test_game_bad_param(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["game", "pursuit", "--param", "slip"]) == 2
    assert "key=value" in capsys.readouterr().err
    assert main(["game", "pursuit", "--param", "slip=2.0"]) == 2
    assert "slip" in capsys.readouterr().err


def test_parse_params_types() -> None:
    assert parse_params(["a=1", "b=0.5", "c=true", "d=text"]) == {"a": 1, "b": 0.5, "c": True, "d": "text"}
    with pytest.raises(ValueError, match="empty key"):
        parse_params(["=3"])


def test_every_subcommand_and_option_has_help() -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, subparser in sub.choices.items():  # type: ignore[attr-defined]
        helps = {c.dest: c.help for c in sub._choices_actions}  # type: ignore[attr-defined]
        assert helps.get(name), f"subcommand {name} has no help"
        for action in subparser._actions:
            if action.dest == "help":
                continue
            assert action.help, f"are-ref {name}: option {action.dest} has no help text"


def test_demo_writes_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--quick", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    report = tmp_path / "report.md"
    assert str(report) in out
    text = report.read_text()
    assert "Nature's worst case" in text and "robust stage game" in text
    results = json.loads((tmp_path / "results.json").read_text())
    assert {"worst_case", "stage"} <= set(results)
