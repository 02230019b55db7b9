"""Check that the virtualenv holds exactly the lock file: ``pip freeze`` against the lock, then ``pip check``.

Usage: ``python .ci/check_lock.py requirements.lock torch==2.13.0`` (run by ``make test`` and after every install).
It fails, naming every difference, when a distribution is missing, has another version, or is installed but not
locked (a stale or hand-modified ``.venv`` must not pass by accident). torch is pinned in the Makefile, not in the
lock: its version is the second argument (a local label such as ``+cpu`` is accepted). pip itself and the project's
own editable install (checked to be present) are the only other distributions allowed.
"""

from __future__ import annotations

import importlib.metadata
import re
import subprocess
import sys
from pathlib import Path

ALLOWED_UNLOCKED = {"pip", "are-ref"}


def normalise(name: str) -> str:
    """PEP 503 normalisation of a distribution name."""
    return re.sub(r"[-_.]+", "-", name).lower()


def read_lock(path: Path) -> dict[str, str]:
    """name → version of every ``name==version`` line of a pip-compile / uv lock file."""
    pins: dict[str, str] = {}
    for line in path.read_text(encoding="utf-8").splitlines():
        m = re.match(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s\\;]+)", line)
        if m:
            pins[normalise(m.group(1))] = m.group(2)
    if not pins:
        raise SystemExit(f"{path}: no 'name==version' lines: not a lock file")
    return pins


def installed(python: str) -> dict[str, str]:
    """name → version of ``pip freeze --all --exclude-editable`` (the project's editable install is checked apart)."""
    out = subprocess.run(
        [python, "-m", "pip", "freeze", "--all", "--exclude-editable", "--disable-pip-version-check"],
        check=True, capture_output=True, text=True,
    ).stdout
    found: dict[str, str] = {}
    for line in out.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        if " @ " in line:  # a direct reference (a local wheel or URL) is never what the lock installs
            found[normalise(line.split(" @ ")[0])] = "(direct reference: " + line.split(" @ ", 1)[1] + ")"
        elif "==" in line:
            name, version = line.split("==", 1)
            found[normalise(name)] = version.strip()
    return found


def main(argv: list[str]) -> int:
    if len(argv) != 2 or not argv[1].startswith("torch=="):
        print("usage: check_lock.py LOCKFILE torch==VERSION", file=sys.stderr)
        return 2
    lock = read_lock(Path(argv[0]))
    torch_version = argv[1].split("==", 1)[1]
    have = installed(sys.executable)
    problems: list[str] = []
    for name, version in sorted(lock.items()):
        if name not in have:
            problems.append(f"missing: {name}=={version}")
        elif have[name] != version:
            problems.append(f"version: {name} is {have[name]}, the lock says {version}")
    tv = have.get("torch")
    if tv is None or tv.split("+")[0] != torch_version:
        problems.append(f"torch: installed {tv}, the Makefile pins {torch_version}")
    try:
        importlib.metadata.version("are-ref")
    except importlib.metadata.PackageNotFoundError:
        problems.append("are-ref itself is not installed (pip install --no-deps -e .)")
    for name in sorted(set(have) - set(lock) - ALLOWED_UNLOCKED - {"torch"}):
        problems.append(f"not in the lock: {name}=={have[name]}")
    check = subprocess.run([sys.executable, "-m", "pip", "check", "--disable-pip-version-check"],
                           capture_output=True, text=True)
    if check.returncode != 0:
        problems.append("pip check: " + (check.stdout + check.stderr).strip().replace("\n", "; "))
    if problems:
        print(f"{sys.prefix} does not match {argv[0]}:", file=sys.stderr)
        for p in problems:
            print(f"  {p}", file=sys.stderr)
        print("Fix: rm -rf .venv && make test (reinstalls from the lock); after editing pyproject.toml, make lock.",
              file=sys.stderr)
        return 1
    print(f"{sys.prefix}: matches {argv[0]} ({len(lock)} locked distributions + torch {tv}); pip check clean")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
