"""are_ref.io: the one atomic writer (whole files only, the umask's mode, nothing left behind) and the table."""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from are_ref import io as are_io
from are_ref.io import markdown_table, write_atomic


@pytest.fixture
def umask() -> Iterator[None]:
    """Restore the process umask after a test that sets it."""
    old = os.umask(0o022)
    os.umask(old)
    try:
        yield
    finally:
        os.umask(old)


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_text_and_bytes_replace_the_whole_file(tmp_path: Path) -> None:
    target = tmp_path / "sub" / "deeper" / "r.md"
    assert write_atomic(target, "one, a longer first version") == target
    write_atomic(target, "two")
    assert target.read_text(encoding="utf-8") == "two"
    write_atomic(str(target), b"\x00\xffbytes")
    assert target.read_bytes() == b"\x00\xffbytes"
    write_atomic(target, "ρ ≥ 0\r\n", encoding="utf-8")
    assert target.read_bytes() == "ρ ≥ 0\r\n".encode()
    assert [p.name for p in target.parent.iterdir()] == ["r.md"]


@pytest.mark.parametrize("mask", [0o022, 0o077, 0o002, 0o000])
def test_mode_is_0666_less_the_umask_like_open(tmp_path: Path, mask: int, umask: None) -> None:
    os.umask(mask)
    atomic, plain = tmp_path / "atomic.txt", tmp_path / "plain.txt"
    write_atomic(atomic, "x")
    with open(plain, "w") as fh:
        fh.write("x")
    assert _mode(atomic) == 0o666 & ~mask == _mode(plain)


def test_mode_is_0644_under_umask_022(tmp_path: Path, umask: None) -> None:
    os.umask(0o022)
    target = tmp_path / "r.json"
    target.write_text("old")
    os.chmod(target, 0o600)
    write_atomic(target, "new")
    assert _mode(target) == 0o644


def test_failed_write_leaves_the_old_file_and_no_temporary(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "r.md"
    write_atomic(target, "old")

    def broken_fsync(fd: int) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(are_io.os, "fsync", broken_fsync)
    with pytest.raises(OSError, match="No space"):
        write_atomic(target, "new " * 10_000)
    monkeypatch.undo()
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["r.md"]


def test_interrupted_write_leaves_the_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A write cut off half-way (a KeyboardInterrupt after some bytes reached the temporary file)."""
    target = tmp_path / "r.bin"
    write_atomic(target, b"old")
    real_fdopen = os.fdopen

    class HalfWriter:
        def __init__(self, fd: int, *args: object, **kwargs: object) -> None:
            self.fh = real_fdopen(fd, "wb")

        def __enter__(self) -> HalfWriter:
            return self

        def __exit__(self, *exc: object) -> None:
            self.fh.close()

        def write(self, data: bytes) -> int:
            self.fh.write(data[: len(data) // 2])
            self.fh.flush()
            raise KeyboardInterrupt

    monkeypatch.setattr(are_io.os, "fdopen", HalfWriter)
    with pytest.raises(KeyboardInterrupt):
        write_atomic(target, b"new" * 1000)
    monkeypatch.undo()
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["r.bin"]


def test_failed_rename_leaves_the_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "r.md"
    write_atomic(target, "old")

    def broken_replace(src: object, dst: object) -> None:
        raise OSError(18, "Invalid cross-device link")

    monkeypatch.setattr(are_io.os, "replace", broken_replace)
    with pytest.raises(OSError, match="cross-device"):
        write_atomic(target, "new")
    monkeypatch.undo()
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["r.md"]


def test_bad_input_writes_nothing(tmp_path: Path) -> None:
    target = tmp_path / "r.md"
    with pytest.raises(TypeError, match="str or bytes"):
        write_atomic(target, 3)  # type: ignore[arg-type]
    with pytest.raises(UnicodeEncodeError):
        write_atomic(target, "\udc80")
    assert list(tmp_path.iterdir()) == []


def test_markdown_table_shape() -> None:
    text = markdown_table(["a", "b"], [[1, 0.5], ["x", np.float64(2.0)], [1 / 3, "y"]])
    lines = text.splitlines()
    assert lines == ["| a | b |", "|---|---|", "| 1 | 0.5 |", "| x | 2 |", "| 0.333333 | y |"]
