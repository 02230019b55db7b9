"""benchmarks/bench_peer.py matches BenchMARL's MADDPG to this project's: the same parameter counts.

BenchMARL lives in its own virtualenv (``make peer`` builds ``.venv-peer``; see the Makefile for why it is not in
``.venv``), so the check runs ``bench_peer --sizes`` there as a subprocess and skips, naming the target, when that
virtualenv is absent. ``make test`` does not build it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PEER_PYTHON = REPO / ".venv-peer" / "bin" / "python"


def _peer_available() -> bool:
    if not PEER_PYTHON.exists():
        return False
    probe = subprocess.run([str(PEER_PYTHON), "-c", "import benchmarl, deep"], cwd=REPO, capture_output=True)
    return probe.returncode == 0


needs_peer = pytest.mark.skipif(
    not _peer_available(), reason="BenchMARL's virtualenv .venv-peer is absent: build it with `make peer`"
)


@needs_peer
def test_bench_peer_matches_the_parameter_counts() -> None:
    """Actors obs 31 -> 500 -> 128 -> 4 and critics (state 75 + joint action 12) -> 1024 -> 512 -> 300 -> 1, one
    per walker, on both sides: the counts computed from Table 3's sizes, and BenchMARL's equal to ours."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    out = subprocess.run([str(PEER_PYTHON), "-m", "benchmarks.bench_peer", "--sizes"], cwd=REPO, env=env,
                         capture_output=True, text=True, timeout=600, check=True)
    sizes = json.loads(out.stdout.strip().splitlines()[-1])
    walkers = 3
    actor = walkers * ((31 * 500 + 500) + (500 * 128 + 128) + (128 * 4 + 4))
    critic = walkers * ((87 * 1024 + 1024) + (1024 * 512 + 512) + (512 * 300 + 300) + (300 + 1))
    assert sizes == {"ours_actor": actor, "ours_critic": critic, "benchmarl_actor": actor, "benchmarl_critic": critic}


def test_the_main_venv_does_not_have_benchmarl() -> None:
    """The peer stays out of .venv (its lock check in make test would fail otherwise)."""
    probe = subprocess.run([sys.executable, "-c", "import benchmarl"], capture_output=True)
    assert probe.returncode != 0
