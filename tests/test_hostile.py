"""Hostile input and faults on the command line, in training and in checkpoints (issue 15): a checkpoint carrying
pickled code is refused and never run; a damaged checkpoint is named and the previous one used; options given twice,
bad seeds and thread counts, unwritable outputs are refused before computing (exit 2); Ctrl-C exits 130 without a
traceback naming the last checkpoint; a fault of the files exits 3 and still records itself; a moved run folder
resumes exactly; every output follows one mode rule; MuJoCo's log stays in the run folder."""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import signal
import stat
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import torch

import deep.train as train_module
from are_ref.cli import build_parser, main
from are_ref.cli_args import EXIT_FAULT, EXIT_INTERRUPTED, key_values, progress_bar
from deep.common import CheckpointError, load_checkpoint, mujoco_log_in, previous_checkpoint, save_checkpoint
from deep.train import TrainConfig, load_learner

torch.set_num_threads(1)

ROOT = Path(__file__).resolve().parent.parent
TINY = ["--env", "tabular:two_state", "--algo", "maddpg", "--preset", "tiny", "--episode-length", "10",
        "--eval-every", "0", "--eval-episodes", "1", "--config", "learning_starts=8", "--config", "batch_size=8",
        "--no-progress", "--no-tensorboard", "--threads", "1"]


def _train(out: Path, episodes: int, *extra: str) -> int:
    return main(["train", *TINY, "--episodes", str(episodes), "--out", str(out), *extra])


def _metrics(out: Path) -> list[dict[str, str]]:
    return list(csv.DictReader((out / "metrics.csv").open()))


class _RunsCode:
    """Unpickling this runs ``open(marker, "w").write("ran")``: the payload of a crafted checkpoint."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Any, ...]:
        return (exec, (f"open({str(self.marker)!r}, 'w').write('ran')",))


# ----------------------------------------------------------------------------------------------------------------
# checkpoints


def test_a_checkpoint_carrying_pickled_code_is_refused_and_never_run(tmp_path: Path,
                                                                      capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert _train(out, 1) == 0
    # the payload is live: loaded the old way (weights_only=False), it writes its marker
    probe, probe_marker = tmp_path / "probe.pt", tmp_path / "probe-ran"
    torch.save({"x": _RunsCode(probe_marker)}, probe)
    torch.load(probe, weights_only=False)
    assert probe_marker.read_text() == "ran"
    # a real checkpoint with the payload slipped in
    marker = tmp_path / "ran"
    ckpt = torch.load(out / "checkpoint.pt", weights_only=True)
    ckpt["rows"] = [_RunsCode(marker)]
    torch.save(ckpt, out / "checkpoint.pt")
    capsys.readouterr()
    assert _train(out, 2, "--resume") == 2
    err = capsys.readouterr().err
    assert "refused" in err and "checkpoint.pt" in err and "exec" in err and "Traceback" not in err
    with pytest.raises(CheckpointError, match="refused"):
        load_learner(out)
    with pytest.raises(CheckpointError, match="refused"):
        load_checkpoint(out / "checkpoint.pt")
    assert not marker.exists()


def test_no_weights_only_false_in_the_project() -> None:
    hits = [str(p.relative_to(ROOT)) for d in ("are_ref", "tabular", "deep", "proofs_check", "tests", "benchmarks")
            for p in (ROOT / d).rglob("*.py") if "weights_only=False" in p.read_text(encoding="utf-8")
            and p.name != "test_hostile.py"]
    assert hits == []


@pytest.mark.parametrize("damage", ["empty", "truncated", "random"])
def test_a_damaged_checkpoint_is_named_and_the_previous_one_resumes_exactly(
        damage: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    straight, run = tmp_path / "straight", tmp_path / "run"
    assert _train(straight, 3, "--checkpoint-every", "1") == 0
    assert _train(run, 2, "--checkpoint-every", "1") == 0
    ckpt = run / "checkpoint.pt"
    assert previous_checkpoint(ckpt) == run / "checkpoint.prev.pt"
    assert load_checkpoint(run / "checkpoint.prev.pt")["episode"] == 1
    data = ckpt.read_bytes()
    ckpt.write_bytes({"empty": b"", "truncated": data[: len(data) // 2], "random": os.urandom(4096)}[damage])
    with pytest.raises(CheckpointError, match="damaged"):
        load_checkpoint(ckpt)
    capsys.readouterr()
    assert _train(run, 3, "--resume") == 0
    err = capsys.readouterr().err
    assert f"{ckpt}: the checkpoint is damaged" in err and "checkpoint.prev.pt (episode 1)" in err
    assert (run / "checkpoint.damaged.pt").read_bytes() != data
    assert (run / "metrics.csv").read_text() == (straight / "metrics.csv").read_text()  # exact, from episode 1
    assert load_checkpoint(run / "checkpoint.prev.pt")["episode"] == 2  # the damaged file never became "previous"


def test_a_damaged_checkpoint_without_a_previous_one_is_exit_2_naming_it(tmp_path: Path,
                                                                         capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    assert _train(run, 1) == 0
    (run / "checkpoint.pt").write_bytes(b"")
    capsys.readouterr()
    assert _train(run, 2, "--resume") == 2
    err = capsys.readouterr().err.strip()
    assert str(run / "checkpoint.pt") in err and "empty file" in err and "no previous checkpoint" in err
    assert "\n" not in err and "Traceback" not in err


def test_checkpoints_hold_tensors_and_plain_data_only(tmp_path: Path) -> None:
    import numpy as np

    with pytest.raises(TypeError, match=r"checkpoint\.f: set"):
        save_checkpoint({"f": {1, 2}}, tmp_path / "c.pt")
    assert not (tmp_path / "c.pt").exists()
    state: dict[str, Any] = {"a": np.arange(6, dtype=">f8").reshape(2, 3), "b": np.float32(1.5),
                             "c": (1, None, [np.int64(3)]), "rng": np.random.default_rng(3).bit_generator.state,
                             "t": torch.ones(2)}
    save_checkpoint(state, tmp_path / "c.pt")
    back = load_checkpoint(tmp_path / "c.pt")
    assert back["a"].dtype == np.dtype(">f8") and np.array_equal(back["a"], state["a"])
    assert back["b"] == 1.5 and back["c"] == (1, None, [3]) and back["rng"] == state["rng"]
    assert torch.equal(back["t"], state["t"])
    # what the file claims is checked too: no object arrays, no compressed (zip-bomb) members
    raw = torch.load(tmp_path / "c.pt", weights_only=True)
    raw["a"]["dtype"] = "O"
    torch.save(raw, tmp_path / "objects.pt")
    with pytest.raises(CheckpointError, match="dtype object"):
        load_checkpoint(tmp_path / "objects.pt")
    import zipfile

    with zipfile.ZipFile(tmp_path / "c.pt") as src, \
            zipfile.ZipFile(tmp_path / "deflated.pt", "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            dst.writestr(info.filename, src.read(info))
    with pytest.raises(CheckpointError, match="compressed archive members"):
        load_checkpoint(tmp_path / "deflated.pt")


# ----------------------------------------------------------------------------------------------------------------
# bad values and repeated options


def _parse_exit(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    return capsys.readouterr().err


@pytest.mark.parametrize("value", ["0", "-2"])
def test_threads_below_one_is_a_named_error(value: str, capsys: pytest.CaptureFixture[str]) -> None:
    err = _parse_exit(["train", "--threads", value], capsys)
    assert "--threads" in err and "positive integer" in err
    with pytest.raises(ValueError, match="threads"):
        TrainConfig(threads=int(value))


@pytest.mark.parametrize("value", ["-1", "99999999999999999999"])
def test_a_seed_out_of_range_names_the_seed(value: str, capsys: pytest.CaptureFixture[str]) -> None:
    for command in (["train"], ["solve", "rps"], ["check"], ["crossval"]):
        err = _parse_exit([*command, "--seed", value], capsys)
        assert "--seed" in err and "0..4294967295" in err
    with pytest.raises(ValueError, match="seed"):
        TrainConfig(seed=int(value))


def test_an_option_given_twice_is_refused_naming_it(capsys: pytest.CaptureFixture[str]) -> None:
    err = _parse_exit(["solve", "matching_pennies", "--rho-int", "0.5", "--rho-int", "0.1"], capsys)
    assert "--rho-int" in err and "more than once" in err
    err = _parse_exit(["train", "--seed", "1", "--episodes", "3", "--seed", "2"], capsys)
    assert "--seed" in err and "more than once" in err
    assert main(["game", "random", "--param", "n_states=2", "--param", "n_states=3"]) == 2
    assert "--param n_states is given more than once" in capsys.readouterr().err
    assert main(["train", *TINY, "--config", "batch_size=16", "--out", "unused"]) == 2
    assert "--config batch_size is given more than once" in capsys.readouterr().err
    with pytest.raises(ValueError, match="--x k is given more than once"):
        key_values(["k=1", "j=2", "k=3"], "--x")


def test_every_option_of_every_subcommand_is_once_only() -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, subparser in sub.choices.items():
        for action in subparser._actions:
            if action.option_strings and not isinstance(action, argparse._HelpAction):
                assert getattr(action, "_are_ref_once", False), f"are-ref {name} {action.option_strings}"


# ----------------------------------------------------------------------------------------------------------------
# outputs checked before computing


def _must_not_run(*args: Any, **kwargs: Any) -> Any:
    raise AssertionError("computed before the output was checked")


def test_outputs_are_checked_before_computing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    import are_ref.demo
    import tabular.cli

    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    monkeypatch.setattr(tabular.cli, "solve_are", _must_not_run)
    monkeypatch.setattr(are_ref.demo, "run_demo", _must_not_run)
    monkeypatch.setattr(train_module, "train", _must_not_run)
    cases = [
        (["solve", "rps", "--json", str(a_file / "out.json")], "is a file, not a folder"),
        (["solve", "rps", "--json", str(tmp_path)], "is a folder"),
        (["solve", "rps", "--json", ""], "--json is empty"),
        (["demo", "--quick", "--out", str(a_file)], "is a file, not a folder"),
        (["demo", "--out", ""], "--out is empty"),
        (["train", "--out", ""], "--out is empty"),
        (["train", "--out", str(a_file)], "is a file, not a folder"),
        (["check", "--out", str(a_file)], "is a file, not a folder"),
        (["crossval", "--json", str(tmp_path)], "is a folder"),
    ]
    for argv, message in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err, (argv, err)


def test_solve_json_into_a_missing_folder_creates_it(tmp_path: Path) -> None:
    target = tmp_path / "missing" / "deeper" / "out.json"
    assert main(["solve", "matching_pennies", "--rho-int", "0.5", "--no-progress", "--json", str(target)]) == 0
    assert json.loads(target.read_text())["converged"] is True


# ----------------------------------------------------------------------------------------------------------------
# resume


def test_a_moved_run_folder_resumes_exactly_from_its_own_configuration(tmp_path: Path) -> None:
    straight, first = tmp_path / "straight", tmp_path / "first"
    assert _train(straight, 4, "--checkpoint-every", "2") == 0
    assert _train(first, 2, "--checkpoint-every", "2") == 0
    moved = tmp_path / "elsewhere" / "moved"
    moved.parent.mkdir()
    first.rename(moved)
    # --resume --out DIR alone: the environment, algorithm, preset, config and seed come from the folder
    assert main(["train", "--resume", "--out", str(moved), "--episodes", "4", "--no-progress"]) == 0
    assert (moved / "metrics.csv").read_text() == (straight / "metrics.csv").read_text()
    info = json.loads((moved / "config.json").read_text())
    assert info["resumes"][-1]["changes"]["out"] == str(moved) and info["train"]["episodes"] == 4
    # an option that contradicts the folder is still refused, naming it
    assert main(["train", "--resume", "--out", str(moved), "--episodes", "5", "--seed", "9", "--no-progress"]) == 2


# ----------------------------------------------------------------------------------------------------------------
# faults


def test_a_run_folder_made_read_only_mid_run_is_a_fault(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    """Simulated (the tests may run as root, whom chmod does not stop): after the first checkpoint every new file
    in the run folder fails as a read-only folder does."""
    real_save, real_write = train_module.save_checkpoint, train_module.write_atomic
    calls = {"save": 0}

    def save(obj: Any, path: Any, **kw: Any) -> Any:
        calls["save"] += 1
        if calls["save"] > 1:
            raise PermissionError(13, "Permission denied", str(path))
        return real_save(obj, path, **kw)

    monkeypatch.setattr(train_module, "save_checkpoint", save)
    run = tmp_path / "run"
    assert _train(run, 4, "--checkpoint-every", "1") == EXIT_FAULT
    err = capsys.readouterr().err
    assert "fault" in err and "Permission denied" in err and "Traceback" not in err
    assert f"{run / 'checkpoint.pt'} (episode 1)" in err and "--resume" in err
    assert f"{run / 'result.json'} records the fault" in err
    assert json.loads((run / "result.json").read_text())["status"] == "fault"

    def write(path: Any, data: Any, **kw: Any) -> Any:
        if Path(path).name == "result.json":
            raise OSError(30, "Read-only file system", str(path))
        return real_write(path, data, **kw)

    calls["save"] = 0
    monkeypatch.setattr(train_module, "write_atomic", write)
    other = tmp_path / "other"
    assert _train(other, 4, "--checkpoint-every", "1") == EXIT_FAULT
    err = capsys.readouterr().err
    assert "result.json could not be written either" in err and "Read-only file system" in err
    assert not (other / "result.json").exists()


# ----------------------------------------------------------------------------------------------------------------
# Ctrl-C


def _start(argv: list[str], cwd: Path) -> subprocess.Popen[bytes]:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([sys.executable, "-m", "are_ref.cli", *argv], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, preexec_fn=default_sigint)


def default_sigint() -> None:
    """In the child before exec: SIGINT back to its default, so that Python installs its KeyboardInterrupt handler
    even where the test process runs with SIGINT ignored (as a pytest-xdist worker can: an ignored signal is
    inherited across exec, and the Ctrl-C tests would then time out)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _collect(stream: Any, into: list[bytes]) -> threading.Thread:
    thread = threading.Thread(target=lambda: into.extend(iter(lambda: stream.read1(4096), b"")), daemon=True)
    thread.start()
    return thread


def _wait_for(condition: Any, proc: subprocess.Popen[bytes], timeout: float = 180.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert proc.poll() is None, "the command ended before it could be interrupted"
        assert time.monotonic() < deadline, "the command did not get going in time"
        time.sleep(0.2)


def _interrupt(proc: subprocess.Popen[bytes], err: list[bytes], reader: threading.Thread) -> str:
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=60)
    finally:
        proc.kill()
    reader.join(timeout=10)
    return b"".join(err).decode()


def test_ctrl_c_during_train_stops_cleanly_naming_the_last_checkpoint(tmp_path: Path) -> None:
    run = tmp_path / "run"
    argv = ["train", *TINY, "--episodes", "100000", "--checkpoint-every", "1", "--out", str(run)]
    proc = _start(argv, tmp_path)
    err: list[bytes] = []
    reader = _collect(proc.stderr, err)
    _wait_for(lambda: (run / "checkpoint.prev.pt").exists(), proc)
    text = _interrupt(proc, err, reader)
    assert proc.returncode == EXIT_INTERRUPTED, text
    assert "are-ref train: interrupted" in text and "Traceback" not in text
    assert f"the last checkpoint is {run / 'checkpoint.pt'} (episode" in text and "--resume --out" in text
    assert json.loads((run / "result.json").read_text())["status"] == "interrupted"
    episode = load_checkpoint(run / "checkpoint.pt")["episode"]
    assert main(["train", "--resume", "--out", str(run), "--episodes", str(episode + 1), "--no-progress"]) == 0
    assert len(_metrics(run)) == episode + 1


def test_ctrl_c_during_solve_exits_130_without_a_traceback(tmp_path: Path) -> None:
    argv = ["solve", "random", "--param", "n_states=60", "--param", "n_actions=4", "--rho-int", "0.5", "--rho-env",
            "0.5", "--method", "homotopy", "--progress"]
    proc = _start(argv, tmp_path)
    err: list[bytes] = []
    reader = _collect(proc.stderr, err)
    _wait_for(lambda: b"homotopy" in b"".join(err), proc)
    text = _interrupt(proc, err, reader)
    assert proc.returncode == EXIT_INTERRUPTED, text
    assert "are-ref solve: interrupted" in text and "Traceback" not in text


# ----------------------------------------------------------------------------------------------------------------
# files: one mode rule, MuJoCo's log, progress bars


@pytest.fixture
def umask_022() -> Iterator[None]:
    old = os.umask(0o022)
    try:
        yield
    finally:
        os.umask(old)


def _modes(folder: Path) -> dict[str, int]:
    return {str(p.relative_to(folder)): stat.S_IMODE(p.stat().st_mode) for p in sorted(folder.rglob("*"))}


def test_every_output_of_a_train_run_and_the_demo_is_0644(tmp_path: Path, umask_022: None) -> None:
    run = tmp_path / "run"
    argv = [a for a in TINY if a != "--no-tensorboard"]
    assert main(["train", *argv, "--episodes", "2", "--checkpoint-every", "1", "--out", str(run)]) == 0
    modes = _modes(run)
    for name in ("checkpoint.pt", "checkpoint.prev.pt", "config.json", "metrics.csv", "result.json"):
        assert modes[name] == 0o644, (name, oct(modes[name]))
    assert any(k.startswith("tb/events.out.tfevents") for k in modes)
    assert {k: oct(v) for k, v in modes.items() if v != (0o755 if (run / k).is_dir() else 0o644)} == {}
    demo = tmp_path / "demo"
    assert main(["demo", "--quick", "--out", str(demo)]) == 0
    modes = _modes(demo)
    assert set(modes) >= {"report.md", "results.json"}
    assert {k: oct(v) for k, v in modes.items() if v != 0o644} == {}


def test_mujoco_log_goes_to_the_run_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    mujoco = pytest.importorskip("mujoco")
    cwd, run = tmp_path / "cwd", tmp_path / "run"
    cwd.mkdir()
    run.mkdir()
    monkeypatch.chdir(cwd)
    xml = ('<mujoco><compiler settotalmass="2"/><worldbody><body><freejoint/><geom size="1"/></body></worldbody>'
           "</mujoco>")
    with mujoco_log_in(run) as log:
        mujoco.MjModel.from_xml_string(xml)  # a deprecation warning, which MuJoCo logs
    assert log == run / "MUJOCO_LOG.TXT" and "settotalmass" in log.read_text()
    assert list(cwd.iterdir()) == []
    assert mujoco.MjLogConfig.get().logfile != str(log)  # restored


def test_a_mamujoco_run_keeps_its_log_in_its_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("gymnasium_robotics")
    cwd, run = tmp_path / "cwd", tmp_path / "run"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    assert main(["train", "--env", "halfcheetah_2x3", "--algo", "maddpg", "--preset", "tiny", "--episodes", "1",
                 "--episode-length", "3", "--eval-every", "0", "--eval-episodes", "1", "--noise", "none",
                 "--config", "learning_starts=2", "--config", "batch_size=2", "--no-progress", "--no-tensorboard",
                 "--threads", "1", "--out", str(run)]) == 0
    assert (run / "MUJOCO_LOG.TXT").exists() and not (cwd / "MUJOCO_LOG.TXT").exists()


def test_progress_bars_are_drawn_only_on_a_terminal(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sys, "stderr", io.StringIO())
    assert progress_bar(range(3)).disable  # not a terminal: no bar
    assert not progress_bar(range(3), enabled=True).disable
    assert progress_bar(range(3), enabled=False).disable

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    monkeypatch.setattr(sys, "stderr", Terminal())
    assert not progress_bar(range(3)).disable


def test_the_homotopy_bar_has_a_total(capsys: pytest.CaptureFixture[str]) -> None:
    from are_ref import games
    from are_ref.spec import UncertaintySpec
    from tabular.are import solve_are

    solve_are(games.make("coordination"), UncertaintySpec(family="kl", rho_int=0.5), method="homotopy",
              progress=True)
    err = capsys.readouterr().err
    assert "homotopy" in err and "/100" in err


# ----------------------------------------------------------------------------------------------------------------
# the one wrapper of the exit codes


def test_run_command_maps_each_kind_of_failure_to_its_code(capsys: pytest.CaptureFixture[str]) -> None:
    from are_ref.cli_args import run_command

    def raising(err: BaseException) -> Any:
        def run(args: argparse.Namespace) -> int:
            raise err

        return run

    noted = OSError(28, "No space left on device")
    noted.add_note("the last checkpoint is X")
    for err, code, words in ((ValueError("bad value"), 2, "error: bad value"),
                             (PermissionError(13, "Permission denied", "f"), 3, "fault: [Errno 13] Permission denied"),
                             (noted, 3, "the last checkpoint is X"), (MemoryError(), 3, "fault: MemoryError"),
                             (KeyboardInterrupt(), 130, "are-ref x: interrupted")):
        assert run_command("x", raising(err), argparse.Namespace()) == code
        text = capsys.readouterr().err
        assert words in text and "Traceback" not in text, text
    with pytest.raises(RuntimeError):  # a bug keeps its traceback
        run_command("x", raising(RuntimeError("bug")), argparse.Namespace())
    assert run_command("x", lambda args: None, argparse.Namespace()) == 0


def test_resume_needs_the_run_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", "--resume", "--no-progress"]) == 2
    assert "--resume needs --out DIR" in capsys.readouterr().err
    assert main(["train", "--resume", "--out", str(tmp_path), "--no-progress"]) == 2
    assert "config.json does not exist" in capsys.readouterr().err
