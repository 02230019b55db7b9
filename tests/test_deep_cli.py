"""``deep.cli``: the ``train`` subcommand on its own parser — help on every option, exit 2 for bad names, a tiny
run end to end, the decomposition flag."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest
import torch

from deep.cli import add_train_parser, parse_overrides

torch.set_num_threads(1)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="are-ref")
    sub = parser.add_subparsers(dest="command", required=True)
    add_train_parser(sub)
    return parser


def _run(argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    return int(args.func(args))


def test_every_option_has_help() -> None:
    sub = _parser()._subparsers._group_actions[0].choices["train"]  # type: ignore[union-attr]
    for action in sub._actions:
        if action.dest != "help":
            assert action.help, action.dest
    text = sub.format_help()
    for opt in ("--env", "--algo", "--noise", "--seed", "--episodes", "--out", "--device", "--resume", "--eval-every",
                "--eval-episodes", "--config", "--decomposition"):
        assert opt in text


@pytest.mark.parametrize("argv", [["train", "--env", "pong"], ["train", "--algo", "ddpg"],
                                  ["train", "--noise", "extreme"], ["train", "--device", "tpu"]])
def test_bad_names_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        _parser().parse_args(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "error:" in err and argv[2] in err


def test_bad_values_exit_2_with_a_named_problem(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert _run(["train", "--env", "tabular:no_such_game", "--out", str(tmp_path / "x"), "--no-progress"]) == 2
    assert "unknown tabular game" in capsys.readouterr().err
    assert _run(["train", "--env", "tabular:two_state", "--config", "bogus=1", "--out", str(tmp_path / "y"),
                 "--no-progress"]) == 2
    assert "unknown config field 'bogus'" in capsys.readouterr().err
    assert _run(["train", "--env", "tabular:two_state", "--config", "novalue", "--out", str(tmp_path / "z")]) == 2
    with pytest.raises(ValueError, match="key=value"):
        parse_overrides(["oops"])


def test_tiny_run_and_resume(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    argv = ["train", "--env", "tabular:two_state", "--algo", "iom", "--noise", "low", "--seed", "3", "--episodes",
            "2", "--preset", "tiny", "--episode-length", "10", "--eval-every", "1", "--eval-episodes", "1",
            "--config", "learning_starts=8", "--config", "batch_size=8", "--out", str(out), "--no-progress"]
    assert _run(argv) == 0
    assert "final eval/return" in capsys.readouterr().out
    assert json.loads((out / "result.json").read_text())["episodes"] == 2
    assert _run(argv) == 2  # the folder holds a run: --resume is required
    more = list(argv)
    more[more.index("--episodes") + 1] = "4"
    assert _run([*more, "--resume"]) == 0
    assert json.loads((out / "result.json").read_text())["episodes"] == 4


def test_decomposition_flag(tmp_path: Path) -> None:
    out = tmp_path / "dec"
    assert _run(["train", "--env", "tabular:two_state", "--decomposition", "--episodes", "2", "--preset", "tiny",
                 "--episode-length", "10", "--config", "learning_starts=8", "--out", str(out), "--no-progress",
                 "--decomposition-levels", "none,high", "--decomposition-rollouts", "2",
                 "--decomposition-fit-steps", "20"]) == 0
    for name in ("decomposition.json", "decomposition.csv", "radar.png", "heatmap.png"):
        assert (out / name).exists(), name
