"""The ``are-ref`` command line: each subcommand works, and bad input gets exit code 2 and a named problem."""

from __future__ import annotations

import json
import sys
import types
from importlib.metadata import EntryPoint
from pathlib import Path
from typing import Any

import pytest

import are_ref.cli as cli
from are_ref import games, load_game
from are_ref.cli import COMMAND_GROUP, build_parser, main, parse_params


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


def _fake_commands(monkeypatch: pytest.MonkeyPatch, values: dict[str, str]) -> None:
    module = types.ModuleType("fake_are_ref_commands")

    def add(subparsers: Any) -> None:
        p = subparsers.add_parser("hello", help="a registered subcommand")
        p.set_defaults(func=lambda args: 0)

    module.add = add  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "fake_are_ref_commands", module)
    eps = [EntryPoint(name, value, COMMAND_GROUP) for name, value in values.items()]

    def fake_entry_points(*, group: str) -> list[EntryPoint]:
        return eps if group == COMMAND_GROUP else []

    monkeypatch.setattr(cli, "entry_points", fake_entry_points)


def test_subcommands_come_from_the_entry_point_group(monkeypatch: pytest.MonkeyPatch,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    """are_ref.cli adds what the group registers: a loadable entry adds its subcommand, one whose optional extra is
    missing is listed as unavailable (exit 2, naming the extra), one of a project package absent from this checkout
    is left out."""
    _fake_commands(monkeypatch, {"hello": "fake_are_ref_commands:add", "needs": "no_such_extra_pkg_xyz.cli:add",
                                 "gone": "deep.no_such_module:add"})
    sub = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    assert list(sub.choices) == ["game", "demo", "hello", "needs"]  # type: ignore[attr-defined]
    assert main(["hello"]) == 0
    assert main(["needs"]) == 2
    assert "no_such_extra_pkg_xyz" in capsys.readouterr().err


def test_help_lists_every_subcommand_of_the_installed_project() -> None:
    """The installed entry points (pyproject.toml) give the umbrella command all of its subcommands."""
    sub = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    expected = {"game", "demo", "solve", "check", "train", "crossval", "sweep", "report"}
    assert expected <= set(sub.choices), "reinstall the project (pip install --no-deps -e .) for new entry points"  # type: ignore[attr-defined]
