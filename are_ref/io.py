"""The project's file writing: one crash-safe writer and one Markdown table.

:func:`write_atomic` is the only atomic writer of the project (the demo, the audit, the deep learners, the
cross-validation and the sweep all call it): it writes to a temporary file in the target's folder, flushes and
fsyncs it, renames it over the target with :func:`os.replace` (atomic on POSIX), then fsyncs the folder so that
the rename itself survives a power cut. A crash at any point leaves either the previous file or the new one,
never half a file, and no temporary file behind (except after a power cut between the temporary's creation and
the rename, when a hidden ``.NAME.*.tmp`` file may remain beside the target).

The new file's mode is ``0o666 & ~umask`` (0644 under the usual umask 022), as for a plain :func:`open`: the
temporary is created with :func:`os.open` and mode 0o666, and the kernel applies the process umask itself (no
``os.umask`` round trip, which would change a process-wide setting under other threads).
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["write_atomic", "markdown_table"]

#: Attempts at a fresh temporary name before giving up (each name has 48 random bits).
_NAME_TRIES = 100


def _open_temporary(folder: Path, name: str) -> tuple[int, Path]:
    """A new file ``folder/.name.XXXXXXXXXXXX.tmp`` opened for writing, created with mode 0o666 & ~umask."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_BINARY", 0)
    for _ in range(_NAME_TRIES):
        tmp = folder / f".{name}.{secrets.token_hex(6)}.tmp"
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"{folder}: no free temporary name for {name!r} after {_NAME_TRIES} tries")


def _fsync_folder(folder: Path) -> None:
    """Make a rename inside ``folder`` durable; a no-op where folders cannot be opened (Windows)."""
    if not hasattr(os, "O_DIRECTORY"):
        return
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic(path: str | os.PathLike[str], data: str | bytes, *, encoding: str = "utf-8") -> Path:
    """Write ``data`` to ``path`` so that a crash never leaves half a file; return the path.

    Args:
        path: the target file; its folder (and parents) are created when missing. An existing file is replaced
            as a whole.
        data: the content: ``str`` (encoded with ``encoding``, newlines written as given) or ``bytes``.
        encoding: the text encoding of a ``str`` ``data`` (default UTF-8); ignored for ``bytes``.

    Returns:
        ``Path(path)``.

    Raises:
        TypeError: ``data`` is neither ``str`` nor ``bytes``.
        UnicodeEncodeError: ``data`` cannot be encoded (nothing is written).
        OSError: the folder cannot be created or written; the previous file, if any, is left as it was and the
            temporary file is removed.

    The file gets mode ``0o666 & ~umask``, as :func:`open` would give a new file.
    """
    if isinstance(data, str):
        payload = data.encode(encoding)
    elif isinstance(data, bytes | bytearray | memoryview):
        payload = bytes(data)
    else:
        raise TypeError(f"write_atomic writes str or bytes, got {type(data).__name__}")
    target = Path(path)
    folder = target.parent
    folder.mkdir(parents=True, exist_ok=True)
    fd, tmp = _open_temporary(folder, target.name)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(payload)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_folder(folder)
    return target


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A GitHub-flavoured Markdown table: one header row, a rule, one line per row.

    Floats are written with 6 significant digits (``f"{v:.6g}"``), everything else with ``str``; a row shorter
    or longer than the header is written as given.
    """

    def cell(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:.6g}"
        return str(v)

    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)
